include(GoogleTest)
# One test executable per source folder; tests mirror the code's layout.
function(demcal_test_suite name)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${name}/*.cpp)
  if(NOT sources)
    return()
  endif()
  add_executable(test_${name} ${sources})
  target_link_libraries(test_${name} PRIVATE ${ARGN} GTest::gtest GTest::gtest_main)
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
