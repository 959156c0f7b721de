# The shared libraries export the public API and nothing else: no Ceres, fmt, Eigen or nlohmann_json
# instantiations, no internals (fit_detail, anonymous namespaces); libmagtrack_core needs no libusb.
#   cmake -DCORE=libmagtrack_core.so -DIO=libmagtrack.so -DNM=nm -DREADELF=readelf -P check_exports.cmake
function(exported lib out)
  execute_process(COMMAND ${NM} -D --defined-only -C "${lib}" RESULT_VARIABLE rc OUTPUT_VARIABLE text)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "${NM} -D ${lib} failed (${rc})")
  endif()
  set(${out} "${text}" PARENT_SCOPE)
endfunction()

foreach(lib CORE IO)
  exported("${${lib}}" text)
  # A symbol of another library: its name (after an optional "typeinfo for" and a template's return
  # type) is in that library's namespace. An internal one: fit_detail, detail or an anonymous namespace
  # in its name (before the parameter list).
  set(other "\n[0-9a-f]+ [A-Za-z] ((typeinfo name for|typeinfo for|vtable for|VTT for|guard variable for) )?([^ (]+ )?(ceres|fmt|Eigen|nlohmann|google|gflags)::[^\n]*")
  set(internal "\n[0-9a-f]+ [A-Za-z] [^(\n]*(fit_detail::|_detail::|magtrack::detail::|anonymous namespace|::Impl::)[^\n]*")
  # The standard library's instantiations (libstdc++ gives namespace std default visibility).
  set(std_instances "\n[0-9a-f]+ [A-Za-z] ((typeinfo name for|typeinfo for|vtable for|VTT for|guard variable for) )?([^ (]+ )?std::[^\n]*")
  string(REGEX MATCHALL "${std_instances}" std_candidates "\n${text}")
  set(std_leaks "")
  foreach(s IN LISTS std_candidates)  # a magtrack symbol with a std:: return type or argument is ours
    if(NOT s MATCHES "^[^(]*magtrack::")
      list(APPEND std_leaks "${s}")
    endif()
  endforeach()
  string(REGEX MATCHALL "${other}" leaks "\n${text}")
  string(REGEX MATCHALL "${internal}" internals "\n${text}")
  list(APPEND leaks ${internals} ${std_leaks})
  list(LENGTH leaks n)
  if(n GREATER 0)
    list(SUBLIST leaks 0 10 first)
    string(REPLACE ";" "\n" first "${first}")
    message(FATAL_ERROR "${${lib}} exports ${n} symbols that are not magtrack's public API, e.g.\n${first}")
  endif()
  set(${lib}_TEXT "${text}")
endforeach()

# What the public headers promise is there (a sample from each layer).
# The type information and vtables of its classes too: a user catches magtrack::Error, subclasses DfuDevice
# or dynamic_casts a Transport (a version script that missed them would break those only at link time).
foreach(sym "magtrack::DipoleFit::fit(" "magtrack::Tracker::update(" "magtrack::MultiTracker::update(" "magtrack::calibrate(" "magtrack::sim::exact_calibration("
            "magtrack::FrameDecoder::feed(" "magtrack::SensorArray::load(" "magtrack::ColdStart::search("
            "typeinfo for magtrack::Error" "typeinfo name for magtrack::Error")
  string(FIND "${CORE_TEXT}" "${sym}" at)
  if(at EQUAL -1)
    message(FATAL_ERROR "${CORE} does not export ${sym}")
  endif()
endforeach()
foreach(sym "magtrack::Session::next(" "magtrack::open_transport(" "magtrack::RecordingWriter::" "magtrack::open_source("
            "vtable for magtrack::DfuDevice" "typeinfo for magtrack::DfuDevice" "typeinfo for magtrack::Transport")
  string(FIND "${IO_TEXT}" "${sym}" at)
  if(at EQUAL -1)
    message(FATAL_ERROR "${IO} does not export ${sym}")
  endif()
endforeach()

execute_process(COMMAND ${READELF} -d "${CORE}" OUTPUT_VARIABLE dyn)
if(dyn MATCHES "libusb")
  message(FATAL_ERROR "${CORE} needs libusb; the maths library must not")
endif()
string(REGEX MATCHALL "\n" lines "${CORE_TEXT}${IO_TEXT}")
list(LENGTH lines count)
message(STATUS "exports ok: ${count} public symbols in ${CORE} and ${IO}")
