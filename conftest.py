"""Root conftest: every test below this folder (tests/ and src/*/test/) gets the shared ROS fixtures.

They are defined in visirl_tools.testing (see tests/conftest.py for the list).
"""

pytest_plugins = ["visirl_tools.testing"]
