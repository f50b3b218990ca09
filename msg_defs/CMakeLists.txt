cmake_minimum_required(VERSION 3.8)
project(mfdi_msgs)

# PyPI-wheel workaround: the ros-jazzy-* wheels export include paths of their build
# machine (/opt/python/...). A no-op on /opt/ros installs. See cmake/fix_wheel_includes.cmake.
include(${CMAKE_CURRENT_LIST_DIR}/cmake/fix_wheel_includes.cmake)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/StatorCurrents.msg"
  "msg/CompressedSignal.msg"
  "msg/FaultEstimate.msg"
  "srv/EvaluateModel.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
