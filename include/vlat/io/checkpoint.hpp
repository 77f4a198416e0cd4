// vlat/io/checkpoint.hpp -- training checkpoints as one safetensors file.
//
// Layout:
//   tensors   "<param name>"                    F32 weights, exactly as save_params writes them
//             "optimizer.<state name>"          optional optimizer state, torch's state keys:
//                                               "optimizer.exp_avg.<param>", "optimizer.exp_avg_sq.<param>"
//                                               (AdamW), "optimizer.momentum_buffer.<param>" (SGD)
//   metadata  "format": "pt", "vlat.checkpoint": "1"
//             "vlat.config":          the model config, JSON
//             "vlat.normalization":   normalization statistics, JSON
//             "vlat.optimizer.steps": {"<param>": step, ...} when optimizer state is present
//             any extra string pairs the caller adds
// Saving is atomic (io/file.hpp). Loading validates the whole file first -- header, every weight
// and state tensor, and the JSON of config, normalization and steps -- and only then writes the
// model and the optimizer, so a malformed checkpoint changes nothing. A NaN or Inf in a weight or
// state tensor is one of the problems (load_options::allow_non_finite, io/params.hpp).
// An optimizer is anything with visit_state(f) calling f(name, shape, span<float>) and slots()
// whose elements have .name and .step (vlat::train::adamw and sgd).
#pragma once

#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/json.hpp"
#include "vlat/io/params.hpp"
#include "vlat/io/safetensors.hpp"

namespace vlat::io {

struct checkpoint_meta {
    json::value config = json::value::make_object();
    json::value normalization = json::value::make_object();
    std::map<std::string, std::string> extra;  // other metadata pairs, stored verbatim
};

template <class O>
concept checkpoint_optimizer = requires(O& o) {
    o.visit_state([](std::string_view, std::span<const std::size_t>, std::span<float>) {});
    o.slots().front().name;
    o.slots().front().step;
};

inline constexpr std::string_view optimizer_prefix = "optimizer.";

namespace detail {

inline void fill_checkpoint_writer(safetensors_writer& w, const checkpoint_meta& meta) {
    for (const auto& [k, v] : meta.extra) w.set_metadata(k, v);
    w.set_metadata("format", "pt");
    w.set_metadata("vlat.checkpoint", "1");
    w.set_metadata("vlat.config", meta.config.dump());
    w.set_metadata("vlat.normalization", meta.normalization.dump());
}

inline json::value parse_meta_json(const safetensors_view& f, const std::string& key, bool required) {
    const auto it = f.metadata().find(key);
    if (it == f.metadata().end()) {
        VLAT_CHECK(!required, "checkpoint: metadata '" << key << "' missing");
        return json::value::make_object();
    }
    json::parse_options po;
    po.what = "JSON";
    try {
        return json::parse(it->second, po);
    } catch (const vlat::error& e) {
        throw vlat::error("checkpoint: metadata '" + key + "': " + e.what());
    }
}

inline checkpoint_meta read_meta(const safetensors_view& f) {
    VLAT_CHECK(f.metadata().count("vlat.checkpoint"), "checkpoint: not a vlat checkpoint (metadata 'vlat.checkpoint' missing)");
    checkpoint_meta m;
    m.config = parse_meta_json(f, "vlat.config", true);
    m.normalization = parse_meta_json(f, "vlat.normalization", true);
    for (const auto& [k, v] : f.metadata())
        if (k != "format" && k.rfind("vlat.", 0) != 0) m.extra.emplace(k, v);
    return m;
}

}  // namespace detail

template <class Model>
void save_checkpoint(const std::string& path, const Model& m, const checkpoint_meta& meta) {
    safetensors_writer w;
    detail::add_params(w, m);
    detail::fill_checkpoint_writer(w, meta);
    w.write(path);
}

template <class Model, checkpoint_optimizer Optimizer>
void save_checkpoint(const std::string& path, const Model& m, const checkpoint_meta& meta, Optimizer& opt) {
    safetensors_writer w;
    detail::add_params(w, m);
    detail::fill_checkpoint_writer(w, meta);
    opt.visit_state([&](std::string_view name, std::span<const std::size_t> shape, std::span<float> data) {
        w.add(std::string(optimizer_prefix) + std::string(name), std::vector<std::size_t>(shape.begin(), shape.end()), data.data());
    });
    json::value steps = json::value::make_object();
    for (const auto& s : opt.slots()) steps.set(s.name, json::value::make_number(std::uint64_t(s.step)));
    w.set_metadata("vlat.optimizer.steps", steps.dump());
    w.write(path);
}

// Weights only (optimizer tensors in the file are ignored). Strict by default. From an already
// parsed file (errors do not name a path) or from a path (they start with it).
template <class Model>
checkpoint_meta load_checkpoint(const safetensors_view& f, Model& m, load_options opt = {}) {
    checkpoint_meta meta = detail::read_meta(f);
    opt.ignore_prefixes.emplace_back(optimizer_prefix);
    const auto slots = detail::model_slots(m, opt.prefix);
    const detail::staged_load st = detail::stage(f, slots, opt, "checkpoint");
    detail::commit(slots, st);
    return meta;
}

template <class Model>
checkpoint_meta load_checkpoint(const std::string& path, Model& m, load_options opt = {}) {
    const safetensors_view f = safetensors_view::load(path);
    try {
        return load_checkpoint(f, m, std::move(opt));
    } catch (const vlat::error& e) {
        throw vlat::error(path + ": " + e.what());
    }
}

// Weights and optimizer state; both validate before either is written.
template <class Model, checkpoint_optimizer Optimizer>
checkpoint_meta load_checkpoint(const std::string& path, Model& m, Optimizer& optim, load_options opt = {}) {
    const safetensors_view f = safetensors_view::load(path);
    try {
        checkpoint_meta meta = detail::read_meta(f);
        VLAT_CHECK(f.metadata().count("vlat.optimizer.steps"), "checkpoint: no optimizer state (metadata 'vlat.optimizer.steps' missing)");
        const json::value steps = detail::parse_meta_json(f, "vlat.optimizer.steps", true);
        VLAT_CHECK(steps.is_object(), "checkpoint: 'vlat.optimizer.steps' must be a JSON object");
        std::vector<std::uint64_t> step_values;
        for (const auto& s : optim.slots()) {
            const json::value* v = steps.find(s.name);
            VLAT_CHECK(v && v->is_u64(), "checkpoint: optimizer step for '" << s.name << "' missing or not a non-negative integer");
            step_values.push_back(v->as_u64());
        }

        opt.ignore_prefixes.emplace_back(optimizer_prefix);
        const auto slots = detail::model_slots(m, opt.prefix);
        const detail::staged_load st = detail::stage(f, slots, opt, "checkpoint");

        std::vector<detail::load_slot> state_slots;
        optim.visit_state([&](std::string_view name, std::span<const std::size_t> shape, std::span<float> data) {
            detail::load_slot s;
            s.file_name = std::string(optimizer_prefix) + std::string(name);
            s.shape.assign(shape.begin(), shape.end());
            s.store = [data](std::span<const float> c, std::size_t at) { std::copy(c.begin(), c.end(), data.begin() + std::ptrdiff_t(at)); };
            state_slots.push_back(std::move(s));
        });
        load_options state_opt;
        state_opt.strict = true;
        state_opt.allow_non_finite = opt.allow_non_finite;
        state_opt.prefix = std::string(optimizer_prefix);
        const detail::staged_load sst = detail::stage(f, state_slots, state_opt, "checkpoint optimizer state");

        detail::commit(slots, st);
        detail::commit(state_slots, sst);
        std::size_t i = 0;
        for (auto& s : optim.slots()) s.step = step_values[i++];
        return meta;
    } catch (const vlat::error& e) {
        throw vlat::error(path + ": " + e.what());
    }
}

}  // namespace vlat::io
