# Stands in for the CMake config of Ubuntu 20.04's pybind11-dev 2.4.3, for the Noetic check
# (tests/test_noetic_compat.py): PyPI's pybind11 2.4.3 ships the headers only. Same interface as far as
# slam_core_cpp uses it: pybind11_add_module(name [NO_EXTRAS] sources...) for the interpreter PYTHON_EXECUTABLE
# (2.4's options parsed as 2.4 does; this stand-in never adds LTO or strips).
set(pybind11_VERSION 2.4.3)
execute_process(
  COMMAND ${PYTHON_EXECUTABLE} -c
    "import pybind11, sysconfig; print(pybind11.get_include()); print(sysconfig.get_paths()['include']); print(sysconfig.get_config_var('EXT_SUFFIX'))"
  OUTPUT_VARIABLE _pybind11_out OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _pybind11_rc)
if(NOT _pybind11_rc EQUAL 0)
  message(FATAL_ERROR "pybind11 not importable by PYTHON_EXECUTABLE=${PYTHON_EXECUTABLE}")
endif()
string(REPLACE "\n" ";" _pybind11_out "${_pybind11_out}")
list(GET _pybind11_out 0 pybind11_INCLUDE_DIR)
list(GET _pybind11_out 1 PYTHON_INCLUDE_DIRS)
list(GET _pybind11_out 2 PYTHON_MODULE_EXTENSION)

function(pybind11_add_module target_name)
  cmake_parse_arguments(ARG "MODULE;SHARED;EXCLUDE_FROM_ALL;NO_EXTRAS;SYSTEM;THIN_LTO" "" "" ${ARGN})
  add_library(${target_name} MODULE ${ARG_UNPARSED_ARGUMENTS})
  target_include_directories(${target_name} SYSTEM PRIVATE ${pybind11_INCLUDE_DIR} ${PYTHON_INCLUDE_DIRS})
  set_target_properties(${target_name} PROPERTIES PREFIX "" SUFFIX "${PYTHON_MODULE_EXTENSION}"
                        CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
endfunction()
