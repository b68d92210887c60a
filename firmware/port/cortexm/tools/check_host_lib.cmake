# Build-time check that the host build produced the core library the self-test vectors need.
if(NOT EXISTS "${LIB}")
    message(FATAL_ERROR "self-test vectors: ${LIB} does not exist. Build the host first "
        "(./gear build, or cmake --preset host && cmake --build build), or point "
        "-DGEAR_HOST_BUILD at a host build directory.")
endif()
