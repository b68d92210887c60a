# Host benchmark of the control core's step (tests/bench/bench_core.py drives it, also under
# valgrind --tool=callgrind). Host only: it reads a clock, the core never does.
foreach(variant float fixed)
    add_executable(bench_core_${variant} bench_core.c)
    target_link_libraries(bench_core_${variant} PRIVATE gear_core_${variant} gear_warnings)
endforeach()
