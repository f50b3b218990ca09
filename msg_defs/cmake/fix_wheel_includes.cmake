# Replace include directories that the PyPI ros-jazzy-* wheels export from their own build
# machine (under /opt/python/, which does not exist here) by this interpreter's Python and
# NumPy include directories. CMake rejects non-existent INTERFACE_INCLUDE_DIRECTORIES of
# imported targets at generate time, so the fix runs deferred, at the end of the top-level
# directory, after every find_package() and rosidl_generate_interfaces() has created its
# imported targets. No file outside this repository is touched; on a regular /opt/ros
# install no path matches and this is a no-op. Needs CMake >= 3.21 (IMPORTED_TARGETS).
if(COMMAND cmake_language)
  function(_mfdi_rewrite_wheel_includes)
    get_property(imported DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
    foreach(target IN LISTS imported)
      get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
      if(NOT dirs)
        continue()
      endif()
      set(rewritten "")
      set(touched FALSE)
      foreach(dir IN LISTS dirs)
        if(NOT dir MATCHES "^/opt/python/")
          list(APPEND rewritten "${dir}")
          continue()
        endif()
        set(touched TRUE)
        if(dir MATCHES "numpy" AND Python3_NumPy_INCLUDE_DIRS)
          list(APPEND rewritten ${Python3_NumPy_INCLUDE_DIRS})
        elseif(dir MATCHES "/include/python" AND Python3_INCLUDE_DIRS)
          list(APPEND rewritten ${Python3_INCLUDE_DIRS})
        endif()
      endforeach()
      if(touched)
        list(REMOVE_DUPLICATES rewritten)
        set_property(TARGET ${target} PROPERTY INTERFACE_INCLUDE_DIRECTORIES "${rewritten}")
      endif()
    endforeach()
  endfunction()
  if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
    cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _mfdi_rewrite_wheel_includes)
  endif()
endif()
