// examples/common/results.hpp -- how the recipe binaries store one run's numbers in their run
// store (recipes::run_store): a closed-loop rate as {"successes", "n", "mean_steps"}. Doubles
// round-trip exactly through the shortest decimal text, so a resumed run pools to the same
// tables as a computed one. recipe_fingerprint(program, format, o) starts a run fingerprint with
// the settings every suite-based recipe shares; the binary adds its own.
#pragma once

#include <cstdint>
#include <string>
#include <utility>

#include "vlat/io/json.hpp"
#include "vlat/sim/eval.hpp"
#include "vlat/sim/tasks.hpp"

namespace vlat::examples {

inline io::json::value rate_to_json(const sim::rate& r) {
    using io::json::value;
    value o = value::make_object();
    o.set("successes", value::make_number(std::uint64_t(r.successes)));
    o.set("n", value::make_number(std::uint64_t(r.n)));
    o.set("mean_steps", value::make_number(r.mean_steps));
    return o;
}

inline sim::rate rate_from_json(const io::json::value& v) {
    return {int(v.at("successes").as_u64()), int(v.at("n").as_u64()), v.at("mean_steps").as_double()};
}

// {"program", "format", "quick", "suites", "tasks_per_suite", "demos_per_task", "steps", "batch",
// "lr", "eval_inits", "eval_first_init"} of options o.
template <class O>
io::json::value recipe_fingerprint(const std::string& program, std::uint64_t format, const O& o) {
    using io::json::value;
    value c = value::make_object();
    c.set("program", value::make_string(program));
    c.set("format", value::make_number(format));
    c.set("quick", value::make_bool(o.quick));
    value sl = value::make_array();
    for (auto s : o.suites) sl.push_back(value::make_string(std::string(sim::suite_name(s))));
    c.set("suites", std::move(sl));
    c.set("tasks_per_suite", value::make_number(std::uint64_t(o.tasks)));
    c.set("demos_per_task", value::make_number(std::uint64_t(o.demos)));
    c.set("steps", value::make_number(std::uint64_t(o.steps)));
    c.set("batch", value::make_number(std::uint64_t(o.batch)));
    c.set("lr", value::make_number(double(o.lr)));
    c.set("eval_inits", value::make_number(std::uint64_t(o.eval_inits)));
    c.set("eval_first_init", value::make_number(std::uint64_t(o.eval_first)));
    return c;
}

}  // namespace vlat::examples
