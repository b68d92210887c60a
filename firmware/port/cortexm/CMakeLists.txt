# firmware/port/cortexm: the Cortex-M images (added by firmware/CMakeLists.txt when cross-compiling
# with cmake/arm-none-eabi.cmake; see the ARM presets in CMakePresets.json).
#
#   GEAR_BOARD   stm32f405 (Cortex-M4F, bxCAN, the application image)
#                stm32f072 (Cortex-M0, bxCAN, the application image)
#                mps2-an386 (QEMU, Cortex-M4F) / microbit (QEMU, nRF51 Cortex-M0): self-test images
#   GEAR_NUMERIC float | fixed   (GEAR_FIXED_POINT = 0 | 1 for every source)
#   GEAR_CPU     from the toolchain file; must match the board
#
# The core, CAN codec and application sources are compiled here from their folders, unchanged,
# with the cross compiler and the gear_warnings flags. Unsupported combinations stop at configure
# time with a message (tests/test_arm_images.py checks this).

set(GEAR_BOARD "" CACHE STRING "Cortex-M board: stm32f405, stm32f072, mps2-an386, microbit")
set_property(CACHE GEAR_BOARD PROPERTY STRINGS stm32f405 stm32f072 mps2-an386 microbit)
set(GEAR_NUMERIC "fixed" CACHE STRING "numeric build of the control core: float or fixed")
set_property(CACHE GEAR_NUMERIC PROPERTY STRINGS float fixed)
set(GEAR_HOST_BUILD "${CMAKE_SOURCE_DIR}/build" CACHE PATH
    "the host CMake build whose core libraries make the self-test vectors")
set(GEAR_STACK_SIZE "" CACHE STRING "stack bytes reserved by the linker script (empty: board default)")
set(GEAR_CLOCK "" CACHE STRING
    "STM32 clock source: crystal (8 MHz HSE crystal), bypass (8 MHz clock on OSC_IN, e.g. a Nucleo's ST-LINK MCO), \
hsi (internal RC); empty: the board's default (gear_board.h)")
set_property(CACHE GEAR_CLOCK PROPERTY STRINGS "" crystal bypass hsi)
option(GEAR_PIL "mps2-an386, microbit: the processor-in-the-loop application image (SLCAN on the UART, \
pil/) instead of the self-test" OFF)

set(_boards_m4 stm32f405 mps2-an386)
set(_boards_m0 stm32f072 microbit)
if(GEAR_BOARD IN_LIST _boards_m4)
    set(_want_cpu cortex-m4)
elseif(GEAR_BOARD IN_LIST _boards_m0)
    set(_want_cpu cortex-m0)
else()
    message(FATAL_ERROR "GEAR_BOARD='${GEAR_BOARD}' is not supported: use stm32f405, stm32f072, "
        "mps2-an386 or microbit (or a preset: cmake --list-presets)")
endif()
if(NOT GEAR_CPU STREQUAL _want_cpu)
    message(FATAL_ERROR "GEAR_BOARD=${GEAR_BOARD} is a ${_want_cpu}, but GEAR_CPU=${GEAR_CPU}")
endif()
if(GEAR_NUMERIC STREQUAL "fixed")
    set(_fixed 1)
elseif(GEAR_NUMERIC STREQUAL "float")
    set(_fixed 0)
    if(GEAR_CPU STREQUAL "cortex-m0")
        message(FATAL_ERROR "GEAR_NUMERIC=float is not supported on ${GEAR_CPU} (${GEAR_BOARD}): it has no "
            "FPU, every float operation would be a soft-float library call. Use GEAR_NUMERIC=fixed.")
    endif()
else()
    message(FATAL_ERROR "GEAR_NUMERIC '${GEAR_NUMERIC}' is not supported: use float or fixed")
endif()
if(GEAR_BOARD MATCHES "^stm32")
    set(_image app)
else()
    set(_image selftest)
endif()
if(GEAR_PIL)
    # pil/gear_pil_uart.h: UART drivers for the QEMU boards (CMSDK UART0, nRF51 UART0).
    if(NOT GEAR_BOARD STREQUAL "mps2-an386" AND NOT GEAR_BOARD STREQUAL "microbit")
        message(FATAL_ERROR "GEAR_PIL=ON is supported on the QEMU boards mps2-an386 and microbit only (their UART "
            "carries SLCAN); ${GEAR_BOARD} has no PIL UART driver")
    endif()
    set(_image pil)
endif()
set(_clock_def "")
if(GEAR_CLOCK STREQUAL "crystal")
    set(_clock_def GEAR_BOARD_CLOCK=GEAR_CLOCK_HSE_CRYSTAL)
elseif(GEAR_CLOCK STREQUAL "bypass")
    set(_clock_def GEAR_BOARD_CLOCK=GEAR_CLOCK_HSE_BYPASS)
elseif(GEAR_CLOCK STREQUAL "hsi")
    set(_clock_def GEAR_BOARD_CLOCK=GEAR_CLOCK_HSI)
elseif(NOT GEAR_CLOCK STREQUAL "")
    message(FATAL_ERROR "GEAR_CLOCK '${GEAR_CLOCK}' is not supported: use crystal, bypass, hsi or leave it empty "
        "(the board's default)")
endif()
if(_clock_def AND NOT GEAR_BOARD MATCHES "^stm32")
    message(FATAL_ERROR "GEAR_CLOCK applies to the STM32 boards only (GEAR_BOARD=${GEAR_BOARD})")
endif()
string(REPLACE "-" "_" _board_id "${GEAR_BOARD}")
string(TOUPPER "${_board_id}" _board_macro)

set(FW ${CMAKE_SOURCE_DIR}/firmware)
set(PORT ${CMAKE_CURRENT_SOURCE_DIR})

# The shared sources, from their folders (no test or bench programs).
file(GLOB GEAR_CORE_SOURCES CONFIGURE_DEPENDS ${FW}/core/*.c)
if(NOT GEAR_CORE_SOURCES)
    message(FATAL_ERROR "no control core sources in ${FW}/core")
endif()
set(_inc ${PORT} ${PORT}/selftest ${FW}/core)

file(GLOB GEAR_CAN_SOURCES CONFIGURE_DEPENDS ${FW}/can/*.c ${FW}/can/generated/*.c)
file(GLOB GEAR_APP_SOURCES CONFIGURE_DEPENDS ${FW}/app/*.c)
# The tuning options (gear_app_opts.c) are the PIL image's only: the STM32 images take no options.
list(FILTER GEAR_APP_SOURCES EXCLUDE REGEX "/gear_app_opts\\.c$")
if(NOT GEAR_CAN_SOURCES OR NOT GEAR_APP_SOURCES)
    message(FATAL_ERROR "the Cortex-M images need the firmware/can and firmware/app sources")
endif()
list(APPEND _inc ${FW}/can ${FW}/can/generated ${FW}/app)
set(_sources ${PORT}/gear_startup.c ${GEAR_CORE_SOURCES} ${GEAR_CAN_SOURCES} ${GEAR_APP_SOURCES})
if(GEAR_CPU STREQUAL "cortex-m0")
    # The STM32F072 image must fit 32 KiB of flash: the codec and the application layer are
    # compiled for size there (the core marks its own cold and init paths, gear_num.h GEAR_SIZE_FN).
    set_source_files_properties(${GEAR_CAN_SOURCES} ${GEAR_APP_SOURCES} PROPERTIES COMPILE_OPTIONS -Os)
endif()
if(_image STREQUAL "app")
    if(GEAR_BOARD STREQUAL "stm32f405")
        set(_clock ${PORT}/gear_clock_stm32f4.c)
    else()
        set(_clock ${PORT}/gear_clock_stm32f0.c)
    endif()
    list(APPEND _sources ${PORT}/gear_clock.c ${_clock} ${PORT}/gear_bxcan.c ${PORT}/gear_bxcan_timing.c
        ${PORT}/gear_tick.c ${PORT}/gear_iwdg.c ${PORT}/gear_boot.c ${PORT}/gear_app_main.c)
    set(_name gear_${_board_id}_${GEAR_NUMERIC})
elseif(_image STREQUAL "pil")
    # The application main in lock-step with the SLCAN driver behind gear_bxcan.h (pil/gear_slcan.h).
    list(APPEND _inc ${PORT}/pil)
    list(APPEND _sources ${PORT}/gear_semihost.c ${PORT}/gear_tick.c ${PORT}/pil/gear_slcan.c
        ${PORT}/pil/gear_pil_main.c ${FW}/app/gear_app_opts.c)
    set(_name gear_pil_${_board_id}_${GEAR_NUMERIC})
else()
    # Self-test vectors from the host build (tools/gear_vectors_host.c, compiled with the host
    # compiler and linked to the host core library of the same numeric build).
    find_program(GEAR_HOST_CC NAMES cc gcc clang)
    if(NOT GEAR_HOST_CC)
        message(FATAL_ERROR "the self-test vectors need a host C compiler (Debian package build-essential)")
    endif()
    set(_vec ${CMAKE_CURRENT_BINARY_DIR}/vectors)
    set(_gen_src ${PORT}/tools/gear_vectors_host.c ${PORT}/selftest/gear_selftest_cases.c)
    set(_host_inc -I${FW}/core -I${PORT}/selftest)
    set(_lib_fixed ${GEAR_HOST_BUILD}/firmware/core/libgear_core_fixed.a)
    set(_lib_float ${GEAR_HOST_BUILD}/firmware/core/libgear_core_float.a)
    set(_host_flags -std=c11 -O2 -Wall -Wextra -Werror)
    foreach(_lib ${_lib_fixed} ${_lib_float})
        if(NOT EXISTS ${_lib})
            message(FATAL_ERROR "the self-test vectors need the host build's ${_lib}: build the host first "
                "(./gear build, or cmake --preset host && cmake --build build), or set GEAR_HOST_BUILD")
        endif()
    endforeach()
    add_custom_command(
        OUTPUT ${_vec}/inputs.txt ${_vec}/gear_vec_inputs.h ${_vec}/fixed/gear_vec_expect.h
        COMMAND ${CMAKE_COMMAND} -E make_directory ${_vec}/fixed ${_vec}/float
        COMMAND ${CMAKE_COMMAND} -DLIB=${_lib_fixed} -P ${PORT}/tools/check_host_lib.cmake
        COMMAND ${GEAR_HOST_CC} ${_host_flags} -DGEAR_FIXED_POINT=1 ${_host_inc} ${_gen_src} ${_lib_fixed} -lm
            -o ${_vec}/gen_fixed
        COMMAND ${_vec}/gen_fixed sim 3000 400 ${_vec}/inputs.txt ${_vec}/gear_vec_inputs.h
            ${_vec}/fixed/gear_vec_expect.h
        DEPENDS ${_gen_src} ${_lib_fixed}
        COMMENT "self-test vectors: host fixed-point build in closed loop"
        VERBATIM)
    add_custom_command(
        OUTPUT ${_vec}/float/gear_vec_expect.h
        COMMAND ${CMAKE_COMMAND} -DLIB=${_lib_float} -P ${PORT}/tools/check_host_lib.cmake
        COMMAND ${GEAR_HOST_CC} ${_host_flags} -DGEAR_FIXED_POINT=0 ${_host_inc} ${_gen_src} ${_lib_float} -lm
            -o ${_vec}/gen_float
        COMMAND ${_vec}/gen_float replay ${_vec}/inputs.txt ${_vec}/float/gear_vec_expect.h
        DEPENDS ${_gen_src} ${_lib_float} ${_vec}/inputs.txt
        COMMENT "self-test vectors: host floating-point build on the recorded inputs"
        VERBATIM)
    add_custom_target(gear_selftest_vectors DEPENDS ${_vec}/gear_vec_inputs.h ${_vec}/${GEAR_NUMERIC}/gear_vec_expect.h)
    list(APPEND _inc ${_vec} ${_vec}/${GEAR_NUMERIC})
    list(APPEND _sources ${PORT}/gear_semihost.c ${PORT}/gear_tick.c ${PORT}/selftest/gear_selftest_cases.c
        ${PORT}/selftest/gear_selftest_main.c)
    set(_name gear_selftest_${_board_id}_${GEAR_NUMERIC})
endif()

add_executable(${_name} ${_sources})
set_target_properties(${_name} PROPERTIES SUFFIX ".elf")
target_include_directories(${_name} PRIVATE ${_inc})
target_compile_definitions(${_name} PRIVATE GEAR_FIXED_POINT=${_fixed} GEAR_BOARD_${_board_macro}=1 ${_clock_def})
if(_image STREQUAL "pil")
    target_compile_definitions(${_name} PRIVATE GEAR_PIL=1)
endif()
# -fstack-usage and -fcallgraph-info=su: per-function frames and call edges for the stack bound
# of tests/bench/arm_size.py.
target_compile_options(${_name} PRIVATE -fstack-usage -fcallgraph-info=su)
target_link_libraries(${_name} PRIVATE gear_warnings m)
string(REPLACE "-" "_" _ld "${GEAR_BOARD}")
set(_ld_script ${PORT}/ld/${_ld}.ld)
target_link_options(${_name} PRIVATE -T${_ld_script} -L${PORT}/ld -Wl,-Map=${CMAKE_CURRENT_BINARY_DIR}/${_name}.map
    -Wl,--print-memory-usage -Wl,--no-warn-rwx-segments)
if(GEAR_STACK_SIZE)
    target_link_options(${_name} PRIVATE -Wl,--defsym=GEAR_STACK_SIZE=${GEAR_STACK_SIZE})
endif()
set_property(TARGET ${_name} APPEND PROPERTY LINK_DEPENDS ${_ld_script} ${PORT}/ld/gear_sections.ld)
if(_image STREQUAL "selftest")
    add_dependencies(${_name} gear_selftest_vectors)
endif()
add_custom_command(TARGET ${_name} POST_BUILD
    COMMAND ${CMAKE_OBJCOPY} -O binary $<TARGET_FILE:${_name}> ${CMAKE_CURRENT_BINARY_DIR}/${_name}.bin
    COMMAND ${CMAKE_OBJCOPY} -O ihex $<TARGET_FILE:${_name}> ${CMAKE_CURRENT_BINARY_DIR}/${_name}.hex
    VERBATIM)

# A manifest for the Python tools (arm_size.py, the tests, bench_arm.py).
file(WRITE ${CMAKE_BINARY_DIR}/gear_image.json
"{\"name\": \"${_name}\", \"board\": \"${GEAR_BOARD}\", \"cpu\": \"${GEAR_CPU}\", \"numeric\": \"${GEAR_NUMERIC}\", \
\"image\": \"${_image}\", \"elf\": \"${CMAKE_CURRENT_BINARY_DIR}/${_name}.elf\", \
\"objects\": \"${CMAKE_CURRENT_BINARY_DIR}/CMakeFiles/${_name}.dir\"}\n")
