# firmware/app: supervision + application step, one library per numeric variant of the core.
if(NOT TARGET gear_core_float OR NOT TARGET gear_core_fixed)
    # Not an error while the core is being written; tests/test_can_app.py fails when the app is missing.
    message(WARNING "firmware/app skipped: it needs the core's gear_core_float and gear_core_fixed targets")
    return()
endif()

foreach(variant float fixed)
    if(variant STREQUAL "fixed")
        set(fp 1)
    else()
        set(fp 0)
    endif()
    # gear_app_opts.c: the tuning options of the ports that take them (gear_fw, the PIL image); a
    # program that calls none of it links none of it (a static library's members).
    add_library(gear_app_${variant} STATIC ${CMAKE_CURRENT_SOURCE_DIR}/gear_app.c
        ${CMAKE_CURRENT_SOURCE_DIR}/gear_app_opts.c)
    target_include_directories(gear_app_${variant} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
    target_compile_definitions(gear_app_${variant} PUBLIC GEAR_FIXED_POINT=${fp})
    target_link_libraries(gear_app_${variant} PUBLIC gear_can gear_core_${variant} PRIVATE gear_warnings)
endforeach()

if(NOT CMAKE_CROSSCOMPILING)
    foreach(variant float fixed)
        add_executable(test_gear_app_${variant} tests/test_gear_app.c)
        target_link_libraries(test_gear_app_${variant} PRIVATE gear_app_${variant} gear_check gear_warnings)
        add_test(NAME app_supervision_${variant} COMMAND test_gear_app_${variant})
    endforeach()
    add_executable(test_gear_app_opts tests/test_gear_app_opts.c)
    target_link_libraries(test_gear_app_opts PRIVATE gear_app_float gear_check gear_warnings m)
    add_test(NAME app_tuning_options COMMAND test_gear_app_opts)

    if(GEAR_SANITIZERS)
        # The app step recompiled under ASan + UBSan (the core linked as built).
        add_executable(test_gear_app_san tests/test_gear_app.c gear_app.c ${GEAR_CAN_SOURCES})
        target_include_directories(test_gear_app_san PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${GEAR_CAN_INCLUDE_DIRS})
        target_compile_definitions(test_gear_app_san PRIVATE GEAR_FIXED_POINT=0)
        target_compile_options(test_gear_app_san PRIVATE ${GEAR_SAN_FLAGS})
        target_link_options(test_gear_app_san PRIVATE ${GEAR_SAN_FLAGS})
        target_link_libraries(test_gear_app_san PRIVATE gear_core_float gear_check gear_warnings)
        add_test(NAME app_supervision_asan_ubsan COMMAND test_gear_app_san)
        set_tests_properties(app_supervision_asan_ubsan PROPERTIES ENVIRONMENT "${GEAR_SAN_ENV}")
    endif()
endif()
