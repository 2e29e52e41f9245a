cmake_minimum_required(VERSION 3.21)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

file(GLOB _msg_files RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/msg/*.msg")
list(SORT _msg_files)
rosidl_generate_interfaces(${PROJECT_NAME} ${_msg_files} DEPENDENCIES geometry_msgs)

# The registry's ROS 2 wheels export include directories that do not exist here; build_interfaces.sh passes
# STARMAP_INTERFACES_DIR so this fix applies (a no-op on a normal ROS install, and absent when built elsewhere).
if(DEFINED STARMAP_INTERFACES_DIR)
  include("${STARMAP_INTERFACES_DIR}/fix_wheel_includes.cmake")
endif()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
