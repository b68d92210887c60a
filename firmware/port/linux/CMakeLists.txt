# firmware/port/linux: the firmware as a Linux SocketCAN process (gear_fw_float, gear_fw_fixed) and
# the C ping-pong that is the floor of the bus benchmark (tests/bench/bench_bus.py).
if(CMAKE_CROSSCOMPILING OR NOT CMAKE_SYSTEM_NAME STREQUAL "Linux")
    return()
endif()

add_executable(can_pingpong tools/can_pingpong.c)
target_link_libraries(can_pingpong PRIVATE gear_warnings)

add_library(gear_port_linux STATIC fw_socketcan.c fw_stats.c)
target_include_directories(gear_port_linux PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(gear_port_linux PRIVATE gear_warnings)

foreach(variant float fixed)
    if(TARGET gear_app_${variant})
        add_executable(gear_fw_${variant} gear_fw.c fw_opts.c)
        target_link_libraries(gear_fw_${variant} PRIVATE gear_port_linux gear_app_${variant} gear_warnings)
    else()
        message(WARNING "firmware/port/linux: no gear_app_${variant} target (firmware/app), so no gear_fw_${variant}")
    endif()
endforeach()

add_executable(test_fw_stats tests/test_fw_stats.c)
target_link_libraries(test_fw_stats PRIVATE gear_port_linux gear_check gear_warnings)
add_test(NAME linux_port_stats COMMAND test_fw_stats)
