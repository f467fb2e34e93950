# libFuzzer targets (make fuzz), built with clang: libFuzzer ships in clang's runtime (Debian:
# clang, libclang-rt-14-dev, libomp-14-dev; `.ci/install-deps --fuzz`). Only the sources the
# readers need are compiled here, with coverage instrumentation; the rest of the project (VTK,
# Ceres) is configured but not built.
if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "DEMCAL_FUZZ needs clang (libFuzzer): configure with "
                      "-DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++")
endif()

# clang < 16 cannot capture structured bindings in a lambda (C++20, P1091R3), which
# workflows/io/config.cpp's to_json does. Until that line changes, the fuzz build compiles a copy
# with the bindings captured by init-capture (same meaning); once it changes, the original.
set(config_source ${CMAKE_SOURCE_DIR}/workflows/io/config.cpp)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${config_source})
file(READ ${config_source} config_text)
set(binding_lambda "std::visit([&](auto* target) { j[section][name] = *target; }")
string(FIND "${config_text}" "${binding_lambda}" binding_at)
if(binding_at GREATER_EQUAL 0 AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 16)
  string(REPLACE "${binding_lambda}"
         "std::visit([&, &section = section, &name = name](auto* target) { j[section][name] = *target; }"
         config_text "${config_text}")
  set(config_source ${CMAKE_CURRENT_BINARY_DIR}/config_clang14.cpp)
  file(WRITE ${config_source}.new "${config_text}")
  configure_file(${config_source}.new ${config_source} COPYONLY)  # rewritten only when changed
  message(STATUS "fuzz: compiling workflows/io/config.cpp with a clang-14 workaround (to_json lambda)")
endif()

file(GLOB dem_sources CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/dem/*.cpp)
add_library(demcal_fuzz_readers STATIC ${dem_sources}
  ${config_source}
  ${CMAKE_SOURCE_DIR}/workflows/io/measured_data.cpp
  ${CMAKE_SOURCE_DIR}/workflows/io/hdf5_file.cpp
  ${CMAKE_SOURCE_DIR}/workflows/io/state_io.cpp
  ${DEMCAL_VERSION_SOURCE})
add_dependencies(demcal_fuzz_readers demcal_version_stamp)
target_compile_definitions(demcal_fuzz_readers PRIVATE DEMCAL_NO_FLATTEN)  # dem/simulation.hpp
target_include_directories(demcal_fuzz_readers PUBLIC ${CMAKE_SOURCE_DIR} ${HDF5_INCLUDE_DIRS})
target_link_libraries(demcal_fuzz_readers PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX
  ${HDF5_C_LIBRARIES} toml11::toml11 nlohmann_json::nlohmann_json)
# Sanitizers come from DEMCAL_SANITIZE (as `make fuzz` configures); without it, add them here.
set(fuzz_sanitizers)
if(NOT DEMCAL_SANITIZE)
  set(fuzz_sanitizers -fsanitize=address,undefined -fno-sanitize-recover=undefined
                      -fno-omit-frame-pointer)
endif()
target_compile_options(demcal_fuzz_readers PUBLIC -fsanitize=fuzzer-no-link ${fuzz_sanitizers})
target_link_options(demcal_fuzz_readers PUBLIC ${fuzz_sanitizers})

set(fuzzers)
foreach(name config kfs csv sample)
  add_executable(fuzz_${name} ${CMAKE_CURRENT_SOURCE_DIR}/fuzz_${name}.cpp)
  target_link_libraries(fuzz_${name} PRIVATE demcal_fuzz_readers)
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  list(APPEND fuzzers fuzz_${name})
endforeach()
add_custom_target(demcal_fuzzers DEPENDS ${fuzzers})

# Regenerates the hand-made files of regressions/sample/ (not run by make fuzz).
add_executable(make_sample_regressions ${CMAKE_CURRENT_SOURCE_DIR}/make_sample_regressions.cpp)
target_include_directories(make_sample_regressions PRIVATE ${HDF5_INCLUDE_DIRS})
target_link_libraries(make_sample_regressions PRIVATE ${HDF5_C_LIBRARIES})
target_link_options(make_sample_regressions PRIVATE ${fuzz_sanitizers})
