# Placeholder until the firmware lands (being written now).
cmake_minimum_required(VERSION 3.22)
project(magtrack_firmware LANGUAGES C CXX)
