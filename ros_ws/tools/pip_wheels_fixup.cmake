# Loaded with -DCMAKE_PROJECT_INCLUDE=<this file> when a rosidl package is built against ROS 2
# wheels from PyPI (a venv as the install prefix; design/NOTES.md, "ROS 2 from PyPI").
#
# The wheels' exported CMake targets (<pkg>__rosidl_generator_py) name the include directories of
# the interpreter that built the wheels (/opt/python/cp3XY-cp3XY/include/python3.Y and the numpy
# headers under its site-packages). Those paths do not exist here, and CMake refuses to generate.
# At the end of the top-level CMakeLists (after every find_package), this maps each such missing
# directory of every imported target to the build interpreter's own one. Nothing in the venv is
# modified, and on a ROS 2 install from Debian packages nothing matches and nothing changes.
cmake_minimum_required(VERSION 3.21)   # cmake_language(DEFER), IMPORTED_TARGETS

function(_pip_wheels_fixup_targets)
  if(NOT Python3_EXECUTABLE)
    message(FATAL_ERROR "pip_wheels_fixup: Python3_EXECUTABLE is not set")
  endif()
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" -c
      "import sysconfig, numpy; print(sysconfig.get_paths()['include'] + ';' + numpy.get_include())"
    OUTPUT_VARIABLE _paths OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _rc)
  if(NOT _rc EQUAL 0)
    message(FATAL_ERROR "pip_wheels_fixup: ${Python3_EXECUTABLE} cannot report its include paths")
  endif()
  list(GET _paths 0 _py_include)
  list(GET _paths 1 _np_include)
  if(NOT EXISTS "${_py_include}/Python.h")
    message(FATAL_ERROR "pip_wheels_fixup: no Python.h in ${_py_include}: install the interpreter's "
      "development headers (Debian: python3-dev)")
  endif()
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  set(_fixed 0)
  foreach(_t IN LISTS _targets)
    get_target_property(_dirs ${_t} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_new "")
    set(_changed FALSE)
    foreach(_d IN LISTS _dirs)
      if(NOT EXISTS "${_d}" AND _d MATCHES "/numpy/(_core|core)/include$")
        set(_d "${_np_include}")
        set(_changed TRUE)
      elseif(NOT EXISTS "${_d}" AND _d MATCHES "/include/python3\\.[0-9]+$")
        set(_d "${_py_include}")
        set(_changed TRUE)
      endif()
      list(APPEND _new "${_d}")
    endforeach()
    if(_changed)
      list(REMOVE_DUPLICATES _new)
      set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new}")
      math(EXPR _fixed "${_fixed} + 1")
    endif()
  endforeach()
  message(STATUS "pip_wheels_fixup: include paths remapped on ${_fixed} imported targets")
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _pip_wheels_fixup_targets)
