cmake_minimum_required(VERSION 3.25)
project(demcal VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
# -O3 without -ffast-math: results must not depend on reassociation (1-vs-2-thread identity).
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG -march=x86-64-v3")
add_compile_options(-Wall -Wextra)
# make test-sanitize: AddressSanitizer + UndefinedBehaviorSanitizer on every target; any UB
# report aborts (no recovery), so a test that triggers one fails.
option(DEMCAL_SANITIZE "Build with -fsanitize=address,undefined" OFF)
if(DEMCAL_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED)
find_package(Ceres REQUIRED)
# Ceres as its shared library, whose Eigen is private (hidden symbols). Debian's CeresConfig
# imports the static libceres.a, built for baseline x86-64: its Eigen aligns to 16 bytes and
# allocates with plain malloc, while ours (-march=x86-64-v3: AVX; or ASan) aligns to 32 with an
# offset-based aligned_malloc. Linked statically, one copy of each inline Eigen function is kept
# from either side, so Ceres freed with free() memory our copy had allocated: the double free in
# ceres::Covariance. No Eigen object crosses the Ceres API (raw double pointers only).
get_target_property(ceres_archive Ceres::ceres IMPORTED_LOCATION_RELEASE)
get_filename_component(ceres_lib_dir "${ceres_archive}" DIRECTORY)
find_library(DEMCAL_CERES_SHARED NAMES libceres.so HINTS "${ceres_lib_dir}" NO_DEFAULT_PATH)
if(DEMCAL_CERES_SHARED)
  add_library(demcal_ceres SHARED IMPORTED)
  get_target_property(ceres_includes Ceres::ceres INTERFACE_INCLUDE_DIRECTORIES)
  set_target_properties(demcal_ceres PROPERTIES
    IMPORTED_LOCATION "${DEMCAL_CERES_SHARED}"
    INTERFACE_INCLUDE_DIRECTORIES "${ceres_includes}"
    INTERFACE_LINK_LIBRARIES "Eigen3::Eigen;glog::glog;Threads::Threads")
else()
  message(WARNING "no shared libceres beside ${ceres_archive}: linking the static one, whose "
                  "Eigen ABI may clash with this build's (see the comment above)")
  add_library(demcal_ceres INTERFACE)
  target_link_libraries(demcal_ceres INTERFACE Ceres::ceres)
endif()
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(VTK REQUIRED COMPONENTS CommonCore CommonDataModel IOXML)
find_package(GTest REQUIRED)
find_package(CLI11 REQUIRED)
find_package(toml11 REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(benchmark QUIET)
find_package(MPI COMPONENTS CXX)  # optional: the sweep spreads over the ranks of mpirun

# Version string for provenance: git describe at every build (workflows/io/write_version.cmake).
set(DEMCAL_VERSION_SOURCE ${CMAKE_BINARY_DIR}/generated/demcal_version.cpp)
set(demcal_version_command ${CMAKE_COMMAND} -DSRC=${CMAKE_SOURCE_DIR}
    -DOUT=${DEMCAL_VERSION_SOURCE} -DFALLBACK=${PROJECT_VERSION}
    -P ${CMAKE_SOURCE_DIR}/workflows/io/write_version.cmake)
execute_process(COMMAND ${demcal_version_command})  # so the source exists at configure time
add_custom_target(demcal_version_stamp ALL COMMAND ${demcal_version_command}
                  BYPRODUCTS ${DEMCAL_VERSION_SOURCE} VERBATIM)

add_subdirectory(dem)
add_subdirectory(surrogate)
add_subdirectory(viz)
add_subdirectory(workflows)

enable_testing()
add_subdirectory(tests)

# make fuzz: libFuzzer targets for the readers (clang only; see tests/fuzz/CMakeLists.txt).
option(DEMCAL_FUZZ "Build the libFuzzer targets in tests/fuzz (needs clang)" OFF)
if(DEMCAL_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
