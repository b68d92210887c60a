# CMake toolchain file for the Cortex-M images: Debian's gcc-arm-none-eabi with newlib
# (libnewlib-arm-none-eabi). Selected by the ARM presets in CMakePresets.json.
#
# GEAR_CPU (cache): cortex-m4 (Cortex-M4F, single-precision FPU, hard-float ABI) or cortex-m0
# (ARMv6-M, no FPU, soft-float ABI). The board, the numeric build and their combination are
# checked in firmware/port/cortexm/CMakeLists.txt.
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)

find_program(GEAR_ARM_GCC arm-none-eabi-gcc)
if(NOT GEAR_ARM_GCC)
    message(FATAL_ERROR
        "arm-none-eabi-gcc not found: install the Debian packages gcc-arm-none-eabi and "
        "libnewlib-arm-none-eabi (./gear setup does it from .ci/apt-packages)")
endif()
get_filename_component(_gear_arm_bin "${GEAR_ARM_GCC}" DIRECTORY)
set(CMAKE_C_COMPILER "${GEAR_ARM_GCC}")
set(CMAKE_ASM_COMPILER "${GEAR_ARM_GCC}")
set(CMAKE_OBJCOPY "${_gear_arm_bin}/arm-none-eabi-objcopy" CACHE FILEPATH "objcopy for .bin/.hex")
set(CMAKE_SIZE "${_gear_arm_bin}/arm-none-eabi-size" CACHE FILEPATH "size")
set(CMAKE_NM "${_gear_arm_bin}/arm-none-eabi-nm" CACHE FILEPATH "nm")

# The compiler checks cannot link an executable without our startup code and linker script.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

set(GEAR_CPU "cortex-m4" CACHE STRING "Cortex-M core: cortex-m4 (with FPU) or cortex-m0")
set_property(CACHE GEAR_CPU PROPERTY STRINGS cortex-m4 cortex-m0)
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES GEAR_CPU)

if(GEAR_CPU STREQUAL "cortex-m4")
    set(_gear_cpu_flags "-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16")
elseif(GEAR_CPU STREQUAL "cortex-m0")
    set(_gear_cpu_flags "-mcpu=cortex-m0 -mthumb -mfloat-abi=soft")
else()
    message(FATAL_ERROR "GEAR_CPU='${GEAR_CPU}' is not supported: use cortex-m4 or cortex-m0")
endif()

# Sections per function/object so the linker drops what the image does not call; -fstack-usage
# and -fcallgraph-info=su feed the stack bound of tests/bench/arm_size.py.
set(CMAKE_C_FLAGS_INIT "${_gear_cpu_flags} -ffunction-sections -fdata-sections -fno-common")
set(CMAKE_ASM_FLAGS_INIT "${_gear_cpu_flags}")
set(CMAKE_EXE_LINKER_FLAGS_INIT "${_gear_cpu_flags} -nostartfiles -Wl,--gc-sections")

set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
