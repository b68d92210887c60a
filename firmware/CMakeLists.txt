# Strict warnings, as errors, for every firmware target (libcanard's set, STYLE.md).
add_library(gear_warnings INTERFACE)
target_compile_options(gear_warnings INTERFACE
    -Wall -Wextra -Werror -pedantic -Wconversion -Wsign-conversion -Wdouble-promotion
    -Wfloat-equal -Wundef -Wswitch-enum -Wshadow -Wcast-align -Wstrict-prototypes
    -Wmissing-prototypes -Wvla -Wstack-usage=2048)

# The one check harness of the C unit tests (firmware/testing/gear_check.h).
add_library(gear_check INTERFACE)
target_include_directories(gear_check INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/testing)

# Cortex-M images (toolchain cmake/arm-none-eabi.cmake, the ARM presets of CMakePresets.json):
# only the port is added; it compiles the core, codec and application sources itself.
if(CMAKE_CROSSCOMPILING)
    add_subdirectory(port/cortexm)
    return()
endif()

# Each part in its own folder, added when present.
foreach(part core can app port/linux port/cortexm/host tests)
    if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/${part}/CMakeLists.txt")
        add_subdirectory(${part})
    endif()
endforeach()
