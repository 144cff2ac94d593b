# Building a C/C++ program against transmotion with CMake.
#
#   cargo build --release -p transmotion-capi      # libtransmotion_capi.{so,a} in target/release
#   cmake -S examples/c -B build/c -DTRANSMOTION_ROOT=$PWD
#   cmake --build build/c && build/c/predict tests/fixtures/jrdb-tiny.weights.safetensors
#   build/c/track weights/default.safetensors     # the tracker: frames in, every track predicted
#
# In your own project, copy the block between the markers and set
# TRANSMOTION_ROOT to the transmotion checkout (or wherever you installed
# include/transmotion.h and the library).
cmake_minimum_required(VERSION 3.16)
project(transmotion_example C)

# ---- transmotion ----------------------------------------------------------
set(TRANSMOTION_ROOT "${CMAKE_CURRENT_LIST_DIR}/../.." CACHE PATH "transmotion checkout")
option(TRANSMOTION_STATIC "link libtransmotion_capi.a instead of the shared library" OFF)
find_path(TRANSMOTION_INCLUDE_DIR transmotion.h PATHS "${TRANSMOTION_ROOT}/include" NO_DEFAULT_PATH REQUIRED)
if(TRANSMOTION_STATIC)
  find_library(TRANSMOTION_LIBRARY NAMES libtransmotion_capi.a
               PATHS "${TRANSMOTION_ROOT}/target/release" NO_DEFAULT_PATH REQUIRED)
  add_library(transmotion STATIC IMPORTED)
  # What a Rust static library needs from the system (rustc --print native-static-libs).
  set_target_properties(transmotion PROPERTIES INTERFACE_LINK_LIBRARIES "pthread;dl;m")
else()
  find_library(TRANSMOTION_LIBRARY NAMES transmotion_capi
               PATHS "${TRANSMOTION_ROOT}/target/release" NO_DEFAULT_PATH REQUIRED)
  add_library(transmotion SHARED IMPORTED)
endif()
set_target_properties(transmotion PROPERTIES
  IMPORTED_LOCATION "${TRANSMOTION_LIBRARY}"
  INTERFACE_INCLUDE_DIRECTORIES "${TRANSMOTION_INCLUDE_DIR}")
# ---- end transmotion ------------------------------------------------------

add_executable(predict predict.c)
set_target_properties(predict PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON)
target_link_libraries(predict PRIVATE transmotion)

add_executable(track track.c)
set_target_properties(track PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON)
target_link_libraries(track PRIVATE transmotion)
