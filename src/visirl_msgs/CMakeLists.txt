cmake_minimum_required(VERSION 3.16)
project(visirl_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Keypoints.msg"
  "msg/EpisodeStatus.msg"
  "msg/Metric.msg"
  "msg/TrainingProgress.msg"
  "msg/PrivilegedState.msg"
  "msg/PlanStatus.msg"
  "srv/ResetEpisode.srv"
  DEPENDENCIES std_msgs geometry_msgs
)

# The ROS 2 wheels from PyPI export CMake targets whose include directories point at the wheel
# builder's Python (/opt/python/...), which does not exist here; CMake's generate step then fails with
# "Imported target ... includes non-existent path". Point them at this interpreter's headers instead.
include(cmake/fix_wheel_include_dirs.cmake)
visirl_fix_wheel_include_dirs()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
