# Library: every source of the subfolders (lab, io, calibration, loop, cli) but cli/main.cpp, so
# tests can call the workflows directly.
file(GLOB_RECURSE sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
list(REMOVE_ITEM sources ${CMAKE_CURRENT_SOURCE_DIR}/cli/main.cpp)
add_library(demcal_workflows STATIC ${sources} ${DEMCAL_VERSION_SOURCE})
add_dependencies(demcal_workflows demcal_version_stamp)
target_include_directories(demcal_workflows PUBLIC ${CMAKE_SOURCE_DIR} ${HDF5_INCLUDE_DIRS})
target_link_libraries(demcal_workflows PUBLIC demcal_dem demcal_surrogate demcal_viz
  ${HDF5_C_LIBRARIES} toml11::toml11 nlohmann_json::nlohmann_json CLI11::CLI11)

add_executable(demcal ${CMAKE_CURRENT_SOURCE_DIR}/cli/main.cpp)
target_link_libraries(demcal PRIVATE demcal_workflows)

# Optional MPI (`mpirun -np K demcal sweep`): built in when CMake finds an MPI.
if(MPI_CXX_FOUND)
  target_compile_definitions(demcal_workflows PRIVATE DEMCAL_WITH_MPI)
  target_link_libraries(demcal_workflows PUBLIC MPI::MPI_CXX)
endif()
