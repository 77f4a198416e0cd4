// vlat/kernels/arch/cpu_relax.hpp -- the spin-wait hint of polling loops (thread_pool).
//
// cpu_relax() tells the core that the thread is busy-waiting: PAUSE on x86 (it also avoids the
// memory-order pipeline flush when the polled line changes), YIELD on AArch64, nothing elsewhere.
#pragma once

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#endif

namespace vlat::kernels::arch {

inline void cpu_relax() noexcept {
#if defined(__x86_64__) || defined(__i386__)
    _mm_pause();
#elif defined(__aarch64__)
    __asm__ __volatile__("yield" ::: "memory");
#endif
}

}  // namespace vlat::kernels::arch
