cmake_minimum_required(VERSION 3.16)
project(ductopus_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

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
