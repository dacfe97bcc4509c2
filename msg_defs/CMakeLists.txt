cmake_minimum_required(VERSION 3.16)
project(ductopus_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

# -DDUCTOPUS_INTERFACES_PYTHON_ONLY=ON (scripts/setup with the PyPI-wheel ROS, which has rclpy
# only): generate the C and Python types with the C typesupports (Fast DDS and introspection) but
# not the C++ types and typesupports, half the build time. Every rosidl generator found above has
# registered itself on this extension point; rosidl_generate_interfaces runs what is left.
# Default OFF: a full ROS install gets everything (C++ nodes, rosbag2, ros2 topic).
option(DUCTOPUS_INTERFACES_PYTHON_ONLY "generate only what rclpy needs (no C++ types/typesupports)" OFF)
if(DUCTOPUS_INTERFACES_PYTHON_ONLY)
  list(FILTER AMENT_EXTENSIONS_rosidl_generate_idl_interfaces EXCLUDE REGEX
    "^rosidl_(generator_cpp|typesupport_cpp|typesupport_fastrtps_cpp|typesupport_introspection_cpp):")
  message(STATUS "ductopus_interfaces: Python-only build, generators: ${AMENT_EXTENSIONS_rosidl_generate_idl_interfaces}")
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AttitudeState.msg"
  "msg/AttitudeSetpoint.msg"
  "msg/EsoState.msg"
  "msg/ActuatorCommand.msg"
  "msg/SlotState.msg"
  "msg/SlotArray.msg"
  "msg/MagnetCommand.msg"
  "msg/BoardStatus.msg"
  "srv/SetSlot.srv"
  "srv/AttachLoad.srv"
  DEPENDENCIES std_msgs geometry_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

# ROS 2 wheels from PyPI export include directories of the machine they were built on
# (e.g. /opt/python/cp311-cp311/include/python3.11). CMake's generate step rejects imported
# targets that name non-existent paths, so keep only the directories that exist here.
# On a normal ROS install every path exists and this changes nothing.
if(CMAKE_VERSION VERSION_GREATER_EQUAL "3.21")
  get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _imported)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(_dirs)
      set(_kept "")
      foreach(_dir IN LISTS _dirs)
        if(_dir MATCHES "^\\$<" OR EXISTS "${_dir}")
          list(APPEND _kept "${_dir}")
        endif()
      endforeach()
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
    endif()
  endforeach()
endif()
