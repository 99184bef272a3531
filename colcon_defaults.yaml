# Workspace defaults for colcon (read from the workspace root by colcon-defaults).
build:
  # Python packages are installed as links to src/: editing a .py file needs no rebuild.
  symlink-install: true
  base-paths: [src]
  cmake-args:
    - -DCMAKE_BUILD_TYPE=Release
    - -DBUILD_TESTING=OFF
test:
  base-paths: [src]
