include(GoogleTest)
# One test executable per top source folder, its subfolders included; tests mirror the code's
# layout.
function(demcal_test_suite name)
  file(GLOB_RECURSE sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${name}/*.cpp)
  if(NOT sources)
    return()
  endif()
  add_executable(test_${name} ${sources} ${CMAKE_CURRENT_SOURCE_DIR}/scratch_cleanup.cpp)
  target_link_libraries(test_${name} PRIVATE ${ARGN} GTest::gtest GTest::gtest_main)
  target_include_directories(test_${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})  # shared helpers
  target_compile_definitions(test_${name} PRIVATE
    DEMCAL_SOURCE_DIR="${CMAKE_SOURCE_DIR}" DEMCAL_BINARY="${CMAKE_BINARY_DIR}/workflows/demcal")
  # Passive waits: OpenMP threads spinning on a shared 2-core machine slow tests tenfold.
  gtest_discover_tests(test_${name} DISCOVERY_TIMEOUT 60
                       PROPERTIES TIMEOUT 900 ENVIRONMENT OMP_WAIT_POLICY=passive)
endfunction()

demcal_test_suite(dem demcal_dem)
demcal_test_suite(surrogate demcal_surrogate)
demcal_test_suite(viz demcal_viz demcal_dem)
demcal_test_suite(workflows demcal_workflows)
if(TARGET test_workflows)
  add_dependencies(test_workflows demcal)
endif()

# MPI (optional): a sweep shared by 2 ranks fills one store.
if(MPI_CXX_FOUND AND MPIEXEC_EXECUTABLE)
  add_test(NAME Mpi.SweepOverTwoRanksFillsOneStore
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/workflows/calibration/mpi_sweep.sh $<TARGET_FILE:demcal>
                   ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} 2 ${MPIEXEC_PREFLAGS})
  # Containers run as root, and a small machine may have fewer cores than ranks.
  set_tests_properties(Mpi.SweepOverTwoRanksFillsOneStore PROPERTIES TIMEOUT 300
    ENVIRONMENT "OMP_WAIT_POLICY=passive;OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_rmaps_base_oversubscribe=1")
  if(DEMCAL_SANITIZE)
    # OpenMPI keeps what MPI_Init allocated; its stacks reach OpenMPI's libraries, which the
    # suppressions name, only with the slow unwinder (tests/lsan.supp).
    # Instrumented, its four 250-sphere runs take minutes.
    set_property(TEST Mpi.SweepOverTwoRanksFillsOneStore APPEND PROPERTY ENVIRONMENT
      "ASAN_OPTIONS=detect_leaks=1:fast_unwind_on_malloc=0"
      "LSAN_OPTIONS=suppressions=${CMAKE_CURRENT_SOURCE_DIR}/lsan.supp:print_suppressions=0")
    set_tests_properties(Mpi.SweepOverTwoRanksFillsOneStore PROPERTIES TIMEOUT 1800)
  endif()
endif()
