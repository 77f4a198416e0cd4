// examples/common/args.hpp -- command-line pieces the example binaries share.
//
// Every example has a [[noreturn]] usage(why) that prints its usage and exits: why == "" is
// --help (the described flags on stdout, exit 0), anything else a usage error (why and the
// usage on stderr, exit 2; cli.hpp has the exit codes). These helpers call it on bad input, so a
// wrong flag names itself:
//   flag_value(argc, argv, i, usage)   argv[i + 1] as the value of flag argv[i] (advances i)
//   flag_number(flag, text, usage)     the whole text as a finite number ("--lr: 'x' is not a number")
//   flag_integer<T>(flag, text, usage) the whole text as an integer in T's range
//   suite_of(text, usage)              spatial | object | goal | 10, or the libero_* name
//   split_list(text)                   "a,b,,c" -> {"a", "b", "c"}
//   flag_table                         a binary's flags, parsed in one walk over argv
//   recipe_flags(table, o)             the flags the recipe binaries share, for the members o has
//   default_suites(suites, quick)      libero_spatial (quick) or libero_spatial + libero_object
//   counts_in_range(seeds, tasks, ...) the ranges of the counts every recipe takes
//   check_eval_window(first, inits, usage) the closed-loop init ids first .. first + inits - 1
//                                      lie below the demonstration pool
#pragma once

#include <algorithm>
#include <cstdlib>
#include <functional>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "cli.hpp"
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
    double d = 0;
    const std::string why = parse_real(text, d);
    if (!why.empty()) {
        usage(flag + ": " + why);
        std::exit(exit_usage);
    }
    return d;
}

template <class T>
T flag_integer(const std::string& flag, const std::string& text, usage_fn usage) {
    T v{};
    const std::string why = parse_integer(text, v);
    if (!why.empty()) {
        usage(flag + ": " + why);
        std::exit(exit_usage);
    }
    return v;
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

// The flags of one binary: each entry is a flag's exact spelling and what it does. parse() walks
// argv once; `--flag value` and `--flag=value` are the same; a flag not in the table is
// usage("unknown option '--x'"), a value given to a toggle is usage("--x takes no value"), and
// --help and -h call the help action (usage("") unless help() set another).
//   examples::flag_table flags(usage);
//   flags.toggle("--quick", o.quick).number("--level", o.level).text("--out", o.out);
//   flags.parse(argc, argv);
class flag_table {
public:
    explicit flag_table(usage_fn usage) : usage_(usage) {}

    // --name: on = value.
    flag_table& toggle(std::string name, bool& on, bool value = true) {
        return add(std::move(name), [&on, value](const std::string&, int, char**, int&) { on = value; }, false);
    }
    // --name X: f(flag, X).
    flag_table& with_value(std::string name, std::function<void(const std::string& flag, const std::string& value)> f) {
        return add(std::move(name), [f = std::move(f), u = usage_](const std::string& flag, int argc, char** argv, int& i) {
            f(flag, flag_value(argc, argv, i, u));
        });
    }
    // --name X: dst = X, an integer in T's range for integral T (flag_integer), else a finite
    // number (flag_number).
    template <class T>
    flag_table& number(std::string name, T& dst) {
        return with_value(std::move(name), [&dst, u = usage_](const std::string& flag, const std::string& v) {
            if constexpr (std::is_integral_v<T>) dst = flag_integer<T>(flag, v, u);
            else dst = T(flag_number(flag, v, u));
        });
    }
    // --name X: dst = X.
    flag_table& text(std::string name, std::string& dst) {
        return with_value(std::move(name), [&dst](const std::string&, const std::string& v) { dst = v; });
    }
    // --name X: dst = split_list(X).
    flag_table& list(std::string name, std::vector<std::string>& dst) {
        return with_value(std::move(name), [&dst](const std::string&, const std::string& v) { dst = split_list(v); });
    }
    // --name S (repeatable): appends suite_of(S).
    flag_table& suites(std::string name, std::vector<sim::suite>& dst) {
        return with_value(std::move(name), [&dst, u = usage_](const std::string&, const std::string& v) { dst.push_back(suite_of(v, u)); });
    }
    // What --help and -h do.
    flag_table& help(std::function<void()> f) {
        help_ = std::move(f);
        return *this;
    }

    void parse(int argc, char** argv) const {
        for (int i = 1; i < argc; ++i) {
            const std::string a = argv[i];
            const auto eq = a.rfind("--", 0) == 0 ? a.find('=') : std::string::npos;
            const std::string name = eq == std::string::npos ? a : a.substr(0, eq);
            const auto it = std::find_if(entries_.begin(), entries_.end(), [&](const entry& e) { return e.name == name; });
            if (it != entries_.end() && eq != std::string::npos) {
                if (!it->takes_value) usage_(name + " takes no value");
                // --flag=value: the entry reads its value from a two-word argv of its own.
                std::string value = a.substr(eq + 1);
                std::string flag = name;
                char* pair[2] = {flag.data(), value.data()};
                int j = 0;
                it->run(name, 2, pair, j);
            } else if (it != entries_.end()) {
                it->run(a, argc, argv, i);
            } else if (a == "--help" || a == "-h") {
                help_ ? help_() : usage_("");
            } else {
                usage_("unknown option '" + a + "'");
            }
        }
    }

private:
    using action = std::function<void(const std::string& flag, int argc, char** argv, int& i)>;
    struct entry {
        std::string name;
        action run;
        bool takes_value;
    };

    flag_table& add(std::string name, action run, bool takes_value = true) {
        if (std::any_of(entries_.begin(), entries_.end(), [&](const entry& e) { return e.name == name; }))
            throw std::logic_error("flag_table: " + name + " twice");
        entries_.push_back({std::move(name), std::move(run), takes_value});
        return *this;
    }

    usage_fn usage_;
    std::function<void()> help_;
    std::vector<entry> entries_;
};

// The flags the recipe binaries spell and read the same way; each is added only when O has the
// member, so a binary's options struct decides which of them it takes:
//   quick --quick              seeds --seeds N         suites --suite S (repeatable)
//   tasks --tasks N            demos --demos N         steps --steps N
//   batch --batch N            lr --lr X               eval_inits --eval-inits N
//   axis_inits --axis-inits N  level --level L         pretrain_steps --pretrain-steps N
//   threads --threads N        jobs --jobs N           min_success --min-success P
//   out --out DIR              json --json FILE        only --only KEY[,KEY...]
// Numbers go through flag_number and are converted to the member's type.
template <class O>
void recipe_flags(flag_table& t, O& o) {
    if constexpr (requires { o.quick; }) t.toggle("--quick", o.quick);
    if constexpr (requires { o.seeds; }) t.number("--seeds", o.seeds);
    if constexpr (requires { o.suites; }) t.suites("--suite", o.suites);
    if constexpr (requires { o.tasks; }) t.number("--tasks", o.tasks);
    if constexpr (requires { o.demos; }) t.number("--demos", o.demos);
    if constexpr (requires { o.steps; }) t.number("--steps", o.steps);
    if constexpr (requires { o.batch; }) t.number("--batch", o.batch);
    if constexpr (requires { o.lr; }) t.number("--lr", o.lr);
    if constexpr (requires { o.eval_inits; }) t.number("--eval-inits", o.eval_inits);
    if constexpr (requires { o.axis_inits; }) t.number("--axis-inits", o.axis_inits);
    if constexpr (requires { o.level; }) t.number("--level", o.level);
    if constexpr (requires { o.pretrain_steps; }) t.number("--pretrain-steps", o.pretrain_steps);
    if constexpr (requires { o.threads; }) t.number("--threads", o.threads);
    if constexpr (requires { o.jobs; }) t.number("--jobs", o.jobs);
    if constexpr (requires { o.min_success; }) t.number("--min-success", o.min_success);
    if constexpr (requires { o.out; }) t.text("--out", o.out);
    if constexpr (requires { o.json; }) t.text("--json", o.json);
    if constexpr (requires { o.only; }) t.list("--only", o.only);
}

// The training suites when no --suite was given.
inline void default_suites(std::vector<sim::suite>& suites, bool quick) {
    if (suites.empty()) suites = quick ? std::vector<sim::suite>{sim::suite::spatial}
                                       : std::vector<sim::suite>{sim::suite::spatial, sim::suite::object};
}

// seeds >= 1, tasks 1..tasks_per_suite, demos 1..max_demos (the demonstration pool by default),
// eval inits 1..demo_pool_begin (the init ids below the pool).
inline bool counts_in_range(int seeds, int tasks, int demos, int eval_inits, int max_demos = sim::demo_pool_end - sim::demo_pool_begin) {
    return seeds >= 1 && tasks >= 1 && tasks <= sim::tasks_per_suite && demos >= 1 && demos <= max_demos && eval_inits >= 1 &&
           eval_inits <= sim::demo_pool_begin;
}

// --eval-first F with --eval-inits N evaluates init ids F .. F + N - 1; they must stay below the
// demonstration pool (ids demo_pool_begin and up are training scenes).
inline void check_eval_window(int eval_first, int eval_inits, usage_fn usage) {
    if (eval_first < 0 || eval_first + eval_inits > sim::demo_pool_begin)
        usage("--eval-first " + std::to_string(eval_first) + " + --eval-inits " + std::to_string(eval_inits) +
              " must stay within the evaluation init ids 0.." + std::to_string(sim::demo_pool_begin - 1));
}

}  // namespace vlat::examples
