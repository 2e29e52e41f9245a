# Included by the packaged interface packages (build_interfaces.sh passes STARMAP_INTERFACES_DIR).
# The registry's ROS 2 wheels export the wheel builder's Python and numpy include directories (/opt/python/...)
# on their *__rosidl_generator_py targets; those paths do not exist here and CMake's generate step rejects them.
# Replace them with this interpreter's. On a normal ROS install no entry starts with /opt/python/: a no-op.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  if(_target MATCHES "__rosidl_generator_py$")
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(_dirs)
      list(FILTER _dirs EXCLUDE REGEX "^/opt/python/")
      list(APPEND _dirs ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_dirs}")
    endif()
  endif()
endforeach()

