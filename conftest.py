"""Root conftest: every test below this folder (tests/ and src/*/test/) gets the shared ROS fixtures.

They are defined in visirl_testing.fixtures (see tests/conftest.py for the list).
"""

pytest_plugins = ["visirl_testing.fixtures"]
