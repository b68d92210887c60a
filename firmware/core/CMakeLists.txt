# firmware/core: the control core (numeric layer, GPC, SMC, controller interface).
# Platform independent C11: the same sources build for the host and for arm-none-eabi.
set(GEAR_CORE_SOURCES
    ${CMAKE_CURRENT_SOURCE_DIR}/gear_gpc.c
    ${CMAKE_CURRENT_SOURCE_DIR}/gear_smc.c
    ${CMAKE_CURRENT_SOURCE_DIR}/gear_ctrl.c)

set(GEAR_NUMERIC "float" CACHE STRING "Numeric type of the application images' control core: float or fixed")
set_property(CACHE GEAR_NUMERIC PROPERTY STRINGS float fixed)
if(NOT GEAR_NUMERIC MATCHES "^(float|fixed)$")
    message(FATAL_ERROR "GEAR_NUMERIC must be 'float' or 'fixed', got '${GEAR_NUMERIC}'")
endif()

# GCC's basic-block (SLP) vectoriser packs the step's scalar loads and stores into SSE pairs
# and shuffles them apart again: on the host that costs the short step paths ~10 instructions
# (callgrind, tests/bench/bench_core.py). The core has no loop it would help. Not on ARM (the
# Cortex-M images have no vector unit; firmware/port/cortexm compiles the sources itself).
set(GEAR_CORE_TUNING "")
if(CMAKE_C_COMPILER_ID STREQUAL "GNU")
    set(GEAR_CORE_TUNING -fno-tree-slp-vectorize)
endif()

# gear_core_<variant> (static) and gear_core_<variant>_shared (libgear_core_<variant>.so, ctypes).
function(gear_core_variant variant fixed)
    add_library(gear_core_${variant} STATIC ${GEAR_CORE_SOURCES})
    target_include_directories(gear_core_${variant} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
    target_compile_definitions(gear_core_${variant} PUBLIC GEAR_FIXED_POINT=${fixed})
    target_link_libraries(gear_core_${variant} PRIVATE gear_warnings)
    target_link_libraries(gear_core_${variant} PUBLIC m)
    target_compile_options(gear_core_${variant} PRIVATE ${GEAR_CORE_TUNING})
    set_target_properties(gear_core_${variant} PROPERTIES POSITION_INDEPENDENT_CODE ON)
    if(NOT CMAKE_CROSSCOMPILING)
        add_library(gear_core_${variant}_shared SHARED ${GEAR_CORE_SOURCES})
        target_include_directories(gear_core_${variant}_shared PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
        target_compile_definitions(gear_core_${variant}_shared PUBLIC GEAR_FIXED_POINT=${fixed})
        target_link_libraries(gear_core_${variant}_shared PRIVATE gear_warnings m)
        target_compile_options(gear_core_${variant}_shared PRIVATE ${GEAR_CORE_TUNING})
        set_target_properties(gear_core_${variant}_shared PROPERTIES OUTPUT_NAME gear_core_${variant})
    endif()
endfunction()

gear_core_variant(float 0)
gear_core_variant(fixed 1)

# Host-only double-precision variant of the float build (libgear_core_double.so): a reference
# for the tests, never an image.
if(NOT CMAKE_CROSSCOMPILING)
    add_library(gear_core_double_shared SHARED ${GEAR_CORE_SOURCES})
    target_include_directories(gear_core_double_shared PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
    target_compile_definitions(gear_core_double_shared PUBLIC GEAR_FIXED_POINT=0 GEAR_REAL_DOUBLE=1)
    target_link_libraries(gear_core_double_shared PRIVATE gear_warnings m)
    target_compile_options(gear_core_double_shared PRIVATE ${GEAR_CORE_TUNING})
    set_target_properties(gear_core_double_shared PROPERTIES OUTPUT_NAME gear_core_double)
endif()

# The one the application images link.
add_library(gear_core ALIAS gear_core_${GEAR_NUMERIC})

if(NOT CMAKE_CROSSCOMPILING)
    add_subdirectory(tests)
    add_subdirectory(bench)
endif()
