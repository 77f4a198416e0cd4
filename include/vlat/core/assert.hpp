// vlat/core/assert.hpp -- error type and checks.
//
// VLAT_CHECK(cond, msg) is always on: on failure it throws vlat::error whose message names the
// failed condition, the source location and whatever `msg` streams (dims, values, file offsets).
//     VLAT_CHECK(x.rows() == y.rows(), "linear: x rows " << x.rows() << " != y rows " << y.rows());
// VLAT_DEBUG_ASSERT(cond) is a cheap invariant check compiled out under NDEBUG; it is for
// internal invariants only, never for validating user input.
#pragma once

#include <cstdlib>
#include <sstream>
#include <stdexcept>
#include <string>

namespace vlat {

// Every error vlat raises on bad input is a vlat::error.
class error : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

namespace detail {
[[noreturn]] inline void throw_check_failure(const char* cond, const char* file, int line, const std::string& msg) {
    std::ostringstream os;
    os << msg << " [check `" << cond << "` failed at " << file << ":" << line << "]";
    throw error(os.str());
}
}  // namespace detail

}  // namespace vlat

#define VLAT_CHECK(cond, msg)                                                                 \
    do {                                                                                      \
        if (!(cond)) [[unlikely]] {                                                           \
            std::ostringstream vlat_check_os_;                                                \
            vlat_check_os_ << msg;                                                            \
            ::vlat::detail::throw_check_failure(#cond, __FILE__, __LINE__, vlat_check_os_.str()); \
        }                                                                                     \
    } while (0)

#ifdef NDEBUG
#define VLAT_DEBUG_ASSERT(cond) ((void)0)
#else
#define VLAT_DEBUG_ASSERT(cond)                                                               \
    do {                                                                                      \
        if (!(cond)) [[unlikely]] ::vlat::detail::throw_check_failure(#cond, __FILE__, __LINE__, "internal invariant"); \
    } while (0)
#endif
