# firmware/port/cortexm/host: the register-level start-up code of the STM32 images on the host, on a
# simulated register file (GEAR_HOST_SIM, gear_sim_regs.h; test_boot_sim.c), once per chip. QEMU has no model of the
# STM32 RCC or bxCAN; this is where their init state machine is tested.
set(PORT ${CMAKE_CURRENT_SOURCE_DIR}/..)
foreach(board stm32f405 stm32f072)
    string(TOUPPER ${board} _macro)
    if(board STREQUAL "stm32f405")
        set(_clock ${PORT}/gear_clock_stm32f4.c)
    else()
        set(_clock ${PORT}/gear_clock_stm32f0.c)
    endif()
    add_executable(test_boot_sim_${board} test_boot_sim.c gear_sim_regs.c ${PORT}/gear_boot.c ${PORT}/gear_clock.c ${_clock}
        ${PORT}/gear_bxcan.c ${PORT}/gear_bxcan_timing.c ${PORT}/gear_iwdg.c)
    target_include_directories(test_boot_sim_${board} PRIVATE ${PORT})
    target_compile_definitions(test_boot_sim_${board} PRIVATE GEAR_HOST_SIM=1 GEAR_BOARD_${_macro}=1)
    target_link_libraries(test_boot_sim_${board} PRIVATE gear_check gear_warnings)
    add_test(NAME cortexm_boot_sim_${board} COMMAND test_boot_sim_${board})
endforeach()

# The PIL's SLCAN driver (pil/gear_slcan.c) on a simulated CMSDK UART (test_slcan_sim.c): the receive
# overrun and the full ring that QEMU's UART model cannot produce.
add_executable(test_slcan_sim test_slcan_sim.c gear_sim_regs.c ${PORT}/pil/gear_slcan.c)
target_include_directories(test_slcan_sim PRIVATE ${PORT} ${PORT}/pil)
target_compile_definitions(test_slcan_sim PRIVATE GEAR_HOST_SIM=1 GEAR_BOARD_MPS2_AN386=1)
target_link_libraries(test_slcan_sim PRIVATE gear_check gear_warnings)
add_test(NAME cortexm_slcan_sim COMMAND test_slcan_sim)
