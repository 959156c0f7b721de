// Freestanding C++ runtime pieces: no heap and no exceptions, so these only trap if ever reached.
// (Interfaces have virtual destructors, which reference operator delete; nothing is ever deleted.)
#include <cstddef>

extern "C" [[noreturn]] void Default_Handler();

void operator delete(void*) noexcept { Default_Handler(); }
void operator delete(void*, std::size_t) noexcept { Default_Handler(); }
extern "C" void __cxa_pure_virtual() { Default_Handler(); }
// Static objects' destructors are never run (magtrack_main never returns): registering them
// (-fno-use-cxa-atexit makes the compiler call atexit) is a no-op instead of newlib's table.
extern "C" int atexit(void (*)()) { return 0; }
