// examples/common/results.hpp -- how the recipe binaries store one run's numbers in their run
// store (recipes::run_store): a closed-loop rate as {"successes", "n", "mean_steps"}. Doubles
// round-trip exactly through the shortest decimal text, so a resumed run pools to the same
// tables as a computed one.
#pragma once

#include <cstdint>

#include "vlat/io/json.hpp"
#include "vlat/sim/eval.hpp"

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

}  // namespace vlat::examples
