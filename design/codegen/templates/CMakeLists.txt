# Build the law $name with CMake: lib$name.so and the CSV replay program main.
cmake_minimum_required(VERSION 3.10)
project($name C)
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)  # -std=c99, not gnu99: no FMA contraction across statements
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
add_library($name SHARED $name.c)
target_link_libraries($name m)
add_executable(main main.c $name.c)
target_link_libraries(main m)
