// examples/common/cli.hpp -- the command-line rules every example binary follows (no vlat
// dependency, so the smallest binaries can use it too):
//   exit codes       exit_ok 0, exit_runtime 1 (an error while running), exit_usage 2 (bad
//                    command line), exit_below_min_success 3 (--min-success not reached)
//   parse_integer    the whole text as an integer of type T, in T's range ("-1" is rejected for
//                    unsigned T, "2.9", "1e30", "nan" and "" always): an empty string, else what
//                    is wrong with the text
//   parse_real       the whole text as a finite number
//   wants_help       argv holds --help or -h
//   usage_exit       what a binary's usage(why) does: why == "" is --help (the usage on stdout,
//                    exit 0), else "name: why" and the usage on stderr, exit 2
//   positional_args  for binaries whose arguments are positional: --help prints the usage,
//                    too many arguments or an unknown --flag is a usage error
//   positional_count an integer positional argument >= a minimum, else a usage error
// Help goes to stdout with exit 0; usage errors go to stderr with exit 2.
#pragma once

#include <charconv>
#include <cstdio>
#include <cstdlib>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <system_error>
#include <type_traits>

namespace vlat::examples {

inline constexpr int exit_ok = 0, exit_runtime = 1, exit_usage = 2, exit_below_min_success = 3;

// Parses all of `text` into `out`; returns "" on success, else the reason (for a message that
// starts with the flag's name).
template <class T>
std::string parse_integer(const std::string& text, T& out) {
    static_assert(std::is_integral_v<T> && !std::is_same_v<T, bool>);
    using wide = std::conditional_t<std::is_signed_v<T>, long long, unsigned long long>;
    const char* b = text.data();
    const char* e = b + text.size();
    if (text.empty()) return "'' is not an integer";
    if constexpr (std::is_unsigned_v<T>)
        if (text[0] == '-') return "'" + text + "' is negative";
    if (text[0] == '+') ++b;  // from_chars takes no sign of its own
    wide v{};
    const auto [p, ec] = std::from_chars(b, e, v);
    if (ec == std::errc::result_out_of_range) return "'" + text + "' is out of range";
    if (ec != std::errc{} || p != e) return "'" + text + "' is not an integer";
    if constexpr (std::is_signed_v<T>) {
        if (v < wide(std::numeric_limits<T>::min()) || v > wide(std::numeric_limits<T>::max())) return "'" + text + "' is out of range";
    } else {
        if (v > wide(std::numeric_limits<T>::max())) return "'" + text + "' is out of range";
    }
    out = T(v);
    return "";
}

inline std::string parse_real(const std::string& text, double& out) {
    try {
        std::size_t used = 0;
        const double d = std::stod(text, &used);
        if (used != text.size()) return "'" + text + "' is not a number";
        if (!std::isfinite(d)) return "'" + text + "' is not a finite number";
        out = d;
        return "";
    } catch (const std::out_of_range&) {
        return "'" + text + "' is out of range";
    } catch (const std::exception&) {
        return "'" + text + "' is not a number";
    }
}

inline bool wants_help(int argc, char** argv) {
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--help" || a == "-h") return true;
    }
    return false;
}

[[noreturn]] inline void usage_exit(const char* name, const std::string& why, const char* usage) {
    if (!why.empty()) std::fprintf(stderr, "%s: %s\n", name, why.c_str());
    std::fputs(usage, why.empty() ? stdout : stderr);
    std::exit(why.empty() ? exit_ok : exit_usage);
}

// `usage` is the whole usage text (ends with a newline).
inline void positional_args(int argc, char** argv, int max_args, const char* name, const char* usage) {
    if (wants_help(argc, argv)) {
        std::fputs(usage, stdout);
        std::exit(exit_ok);
    }
    const char* why = nullptr;
    std::string arg;
    for (int i = 1; i < argc && !why; ++i)
        if (argv[i][0] == '-' && argv[i][1] == '-') {
            arg = argv[i];
            why = "unknown option";
        }
    if (!why && argc - 1 > max_args) why = "too many arguments";
    if (why) {
        std::fprintf(stderr, "%s: %s%s%s\n%s", name, why, arg.empty() ? "" : " ", arg.c_str(), usage);
        std::exit(exit_usage);
    }
}

template <class T>
T positional_count(const char* name, const char* what, const char* text, T minimum, const char* usage) {
    T v{};
    std::string why = parse_integer(text, v);
    if (why.empty() && v < minimum) why = "'" + std::string(text) + "' is below " + std::to_string(minimum);
    if (!why.empty()) {
        std::fprintf(stderr, "%s: %s: %s\n%s", name, what, why.c_str(), usage);
        std::exit(exit_usage);
    }
    return v;
}

}  // namespace vlat::examples
