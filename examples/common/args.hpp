// examples/common/args.hpp -- command-line pieces the example binaries share.
//
// Every example has a [[noreturn]] usage(why) that prints its usage and exits with status 2;
// these helpers call it on bad input, so a wrong flag names itself:
//   flag_value(argc, argv, i, usage)   argv[i + 1] as the value of flag argv[i] (advances i)
//   flag_number(flag, text, usage)     the whole text as a number ("--steps: 'x' is not a number")
//   suite_of(text, usage)              spatial | object | goal | 10, or the libero_* name
//   split_list(text)                   "a,b,,c" -> {"a", "b", "c"}
#pragma once

#include <algorithm>
#include <cstdlib>
#include <stdexcept>
#include <string>
#include <vector>

#include "vlat/sim/tasks.hpp"

namespace vlat::examples {

using usage_fn = void (*)(const std::string&);  // prints and exits; never returns

inline std::string flag_value(int argc, char** argv, int& i, usage_fn usage) {
    if (i + 1 >= argc) {
        usage(std::string(argv[i]) + " needs a value");
        std::exit(2);
    }
    return argv[++i];
}

inline double flag_number(const std::string& flag, const std::string& text, usage_fn usage) {
    try {
        std::size_t used = 0;
        const double d = std::stod(text, &used);
        if (used != text.size()) throw std::invalid_argument(text);
        return d;
    } catch (const std::exception&) {
        usage(flag + ": '" + text + "' is not a number");
        std::exit(2);
    }
}

inline sim::suite suite_of(const std::string& text, usage_fn usage) {
    for (auto x : sim::all_suites)
        if (text == sim::suite_name(x) || "libero_" + text == sim::suite_name(x)) return x;
    usage("unknown suite '" + text + "' (spatial, object, goal or 10)");
    std::exit(2);
}

inline std::vector<std::string> split_list(const std::string& text) {
    std::vector<std::string> out;
    std::size_t p = 0;
    while (p <= text.size()) {
        const std::size_t q = std::min(text.find(',', p), text.size());
        if (q > p) out.push_back(text.substr(p, q - p));
        p = q + 1;
    }
    return out;
}

}  // namespace vlat::examples
