// vlat/recipes/runs.hpp -- independent experiment runs: threads, a store of finished runs, resume,
// and the spread of the runs over the ranks of an MPI job.
//
//   run_jobs:            independent runs (one variant and seed each) spread over threads
//   run_store:           one JSON file per finished run under DIR/runs/, valid only for the
//                        configuration it was computed under
//   run_jobs_resumable:  run_jobs over a run_store: loads the stored runs, computes and saves the
//                        missing ones as each finishes, one progress line (with ETA) per run;
//                        with a communicator of P > 1 ranks (resume_options::comm), the missing
//                        runs are dealt over the ranks and every rank ends with the whole set
//   json_equal, format_duration: the helpers they use
// Light on purpose (JSON, files, threads, the communicator interface): a program that only
// schedules runs does not pay for the policies or the world.
#pragma once

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <functional>
#include <mutex>
#include <optional>
#include <set>
#include <span>
#include <sstream>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include "vlat/core/assert.hpp"
#include "vlat/io/file.hpp"
#include "vlat/io/json.hpp"
#include "vlat/kernels/thread_pool.hpp"
#include "vlat/train/comm.hpp"

namespace vlat::recipes {

// Calls fn(i) once for every i in [0, n) on min(jobs, n) threads, the calling thread among them,
// and returns when all calls have finished. The calls must be independent: each builds its own
// model, optimizer, rng and workspaces and writes only its own result slot, so no result depends
// on which thread ran it or when. The first exception thrown by a call is rethrown here once the
// running calls have finished (no new call starts after it). Kernels are bitwise identical at
// any thread count, so jobs = 2 on one kernel thread gives the numbers jobs = 1 gives; with
// jobs > 1 the kernels' default pool must be at one thread (set_default_threads is not safe while
// another thread runs a kernel) and evaluate() must be given one harness thread.
template <class F>
void run_jobs(std::size_t n, std::size_t jobs, F&& fn) {
    VLAT_CHECK(jobs >= 1, "run_jobs: jobs must be >= 1, got " << jobs);
    VLAT_CHECK(jobs == 1 || kernels::default_thread_pool().size() == 1,
               "run_jobs: " << jobs << " jobs need the kernels' default pool at 1 thread, it has "
                            << kernels::default_thread_pool().size() << " (call kernels::set_default_threads(1) first)");
    std::atomic<std::size_t> next{0};
    std::exception_ptr err;
    std::mutex m;
    auto work = [&] {
        for (;;) {
            const std::size_t i = next.fetch_add(1);
            if (i >= n) return;
            try {
                fn(i);
            } catch (...) {
                std::lock_guard<std::mutex> lk(m);
                if (!err) err = std::current_exception();
                next.store(n);
            }
        }
    };
    std::vector<std::thread> ts;
    for (std::size_t j = 1; j < std::min(jobs, n); ++j) ts.emplace_back(work);
    work();
    for (auto& t : ts) t.join();
    if (err) std::rethrow_exception(err);
}

// Structural equality of two JSON values: objects compare as sets of members (order aside; keys
// are unique), arrays element by element, numbers by value (same lexeme, or both integers equal,
// or equal as doubles, so 1 == 1.0 and 0.1 from to_chars equals its re-parse).
inline bool json_equal(const io::json::value& a, const io::json::value& b) {
    using io::json::kind;
    if (a.type() != b.type()) return false;
    switch (a.type()) {
        case kind::null: return true;
        case kind::boolean: return a.as_bool() == b.as_bool();
        case kind::string: return a.as_string() == b.as_string();
        case kind::number:
            if (a.lexeme() == b.lexeme()) return true;
            if (a.is_u64() && b.is_u64()) return a.as_u64() == b.as_u64();
            return a.as_double() == b.as_double();
        case kind::array: {
            const auto &x = a.as_array(), &y = b.as_array();
            if (x.size() != y.size()) return false;
            for (std::size_t i = 0; i < x.size(); ++i)
                if (!json_equal(x[i], y[i])) return false;
            return true;
        }
        case kind::object: {
            if (a.size() != b.size()) return false;
            for (const auto& [k, v] : a.as_object()) {
                const io::json::value* w = b.find(k);
                if (!w || !json_equal(v, *w)) return false;
            }
            return true;
        }
    }
    return false;
}

// "41 s", "2 min 3 s", "1 h 5 min".
inline std::string format_duration(double seconds) {
    const long s = std::lround(std::max(0.0, seconds));
    std::ostringstream os;
    if (s < 60) os << s << " s";
    else if (s < 3600) os << s / 60 << " min " << s % 60 << " s";
    else os << s / 3600 << " h " << (s % 3600) / 60 << " min";
    return os.str();
}

// Finished runs as files: DIR/runs/<key>.json holds {"config": ..., "key": ..., "result": ...}.
// `config` is the fingerprint of everything that determines a run's result except its key (step
// counts, learning rates, data and evaluation settings, a format version); a stored run counts
// only under a config json_equal to it. The code itself is not fingerprinted: after changing what
// a run computes, bump a version member of the config or start fresh.
//   load(key): the stored result, or nullopt when the file is absent, unreadable (truncated,
//              garbage, wrong shape) or stored under another config; the last two are reported
//              once per file through `note` (stderr by default), naming the file, and the run is
//              simply computed again and its file overwritten.
//   save(key, result): writes the file with io::atomic_write_file (temporary + fsync + rename),
//              so a process killed mid-write leaves the old file or the new one, never half.
// Keys become file names: empty keys, '/', ".." and control characters are refused. load and
// save may be called from several threads (distinct keys).
class run_store {
public:
    using note_fn = std::function<void(const std::string&)>;

    run_store(const std::string& dir, io::json::value config, note_fn note = {})
        : runs_dir_(dir + "/runs"), config_(std::move(config)), note_(std::move(note)) {
        VLAT_CHECK(!dir.empty(), "run_store: empty output directory");
        std::error_code ec;
        std::filesystem::create_directories(runs_dir_, ec);
        VLAT_CHECK(!ec, "run_store: cannot create " << runs_dir_ << ": " << ec.message());
    }

    const std::string& runs_dir() const noexcept { return runs_dir_; }
    const io::json::value& config() const noexcept { return config_; }

    static void check_key(const std::string& key) {
        VLAT_CHECK(!key.empty(), "run_store: empty run key");
        VLAT_CHECK(key.find('/') == std::string::npos, "run_store: run key '" << key << "' contains '/'");
        VLAT_CHECK(key.find("..") == std::string::npos, "run_store: run key '" << key << "' contains '..'");
        VLAT_CHECK(std::none_of(key.begin(), key.end(), [](char c) { return (unsigned char)c < 0x20 || c == 0x7f; }),
                   "run_store: run key '" << key << "' contains a control character");
    }
    std::string path_of(const std::string& key) const {
        check_key(key);
        return runs_dir_ + "/" + key + ".json";
    }

    std::optional<io::json::value> load(const std::string& key) const {
        const std::string path = path_of(key);
        std::error_code ec;
        if (!std::filesystem::exists(path, ec)) return std::nullopt;
        io::json::value doc;
        try {
            const auto bytes = io::read_file(path);
            doc = io::json::parse(std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
            VLAT_CHECK(doc.is_object(), "not a JSON object");
            VLAT_CHECK(doc.find("config") && doc.find("key") && doc.find("result"), "not a stored run (config, key, result)");
            VLAT_CHECK(doc.at("key").is_string() && doc.at("key").as_string() == key,
                       "stored under key " << doc.at("key").dump() << ", not '" << key << "'");
        } catch (const std::exception& e) {
            report(path, path + ": unreadable stored run (" + std::string(e.what()) + "); it will be run again");
            return std::nullopt;
        }
        const io::json::value& stored = doc.at("config");
        if (!json_equal(stored, config_)) {
            report(path, path + ": stored under another configuration (differs in " + differing_keys(stored, config_) +
                             "); it will be run again");
            return std::nullopt;
        }
        return doc.at("result");
    }

    void save(const std::string& key, const io::json::value& result) const {
        const std::string path = path_of(key);
        io::json::value doc = io::json::value::make_object();
        doc.set("config", config_);
        doc.set("key", io::json::value::make_string(key));
        doc.set("result", result);
        const std::string text = doc.dump() + "\n";
        io::atomic_write_file(path, std::as_bytes(std::span(text)));
    }

private:
    // The top-level members of two configs that differ: "lr, steps"; "the whole value" when
    // either is not an object.
    static std::string differing_keys(const io::json::value& a, const io::json::value& b) {
        if (!a.is_object() || !b.is_object()) return "the whole value";
        std::set<std::string> keys;
        for (const auto& [k, v] : a.as_object()) {
            const io::json::value* w = b.find(k);
            if (!w || !json_equal(v, *w)) keys.insert(k);
        }
        for (const auto& [k, v] : b.as_object())
            if (!a.find(k)) keys.insert(k);
        std::string out;
        for (const auto& k : keys) out += (out.empty() ? "" : ", ") + k;
        return out;
    }
    void report(const std::string& path, const std::string& message) const {
        {
            std::lock_guard<std::mutex> lk(m_);
            if (!reported_.insert(path).second) return;
        }
        if (note_) note_(message);
        else std::fprintf(stderr, "[harness] %s\n", message.c_str());
    }

    std::string runs_dir_;
    io::json::value config_;
    note_fn note_;
    mutable std::mutex m_;
    mutable std::set<std::string> reported_;
};

struct resume_options {
    bool fresh = false;     // ignore stored runs: compute every index (and overwrite its file)
    bool progress = true;   // one stderr line per finished run
    std::string label = "harness";  // the progress lines' prefix, "[label] ..."
    // Called on every stored result before it is used (e.g. the caller's from-JSON conversion);
    // a throw reports the file and its error on stderr and the run is computed again.
    std::function<void(const io::json::value&)> validate = {};
    // Ranks to spread the missing runs over (an MPI job: train/mpi_comm.hpp); null or one rank:
    // this process computes them all. Every rank must make the same call (same n, keys, store
    // directory and options), as under `mpiexec -n P program args`.
    train::communicator* comm = nullptr;
};

namespace detail {

// root's text on every rank (length, then bytes).
inline std::string broadcast_text(train::communicator& c, std::string text, int root) {
    std::uint64_t len = text.size();
    c.broadcast_values(std::span(&len, 1), root);
    text.resize(static_cast<std::size_t>(len));
    c.broadcast(std::as_writable_bytes(std::span(text.data(), text.size())), root);
    return text;
}

}  // namespace detail

// results[i] for every i in [0, n): the stored run of key_of(i) when store.load finds one, else
// compute(i) -> io::json::value, run through run_jobs on `jobs` threads (its rules apply) and
// saved to the store as soon as it returns, so an interrupted call keeps every finished run and
// the next call with the same store computes only the rest. Keys must be distinct. compute must
// be deterministic in i for a resumed table to equal an uninterrupted one. Progress, per run:
//   [harness] 3/12 runs done (2 resumed), 41 s elapsed, ETA 2 min 3 s
// where the ETA is the work left at the mean time m of the runs computed in this call (m for each
// run not started, m minus its time so far for each run under way) / min(jobs, runs left).
//
// Over P > 1 ranks (opt.comm): rank 0 alone reads the store and decides which runs are missing;
// missing run j (in index order) goes to rank j mod P, which computes it on its `jobs` threads and
// saves it to its own store as it finishes (the progress lines say "[label rank r/P]" and count
// that rank's runs). Then every rank sends every other its results (rank 0 also the stored ones),
// so all ranks return the same vector, and rank 0 saves the runs the others computed (on a shared
// file system it rewrites identical files; on separate disks rank 0's store becomes complete).
// A run that throws on any rank makes the call throw on every rank, after the exchange, with the
// rank and its message, so no rank waits forever for a failed one. Results equal the single-
// process ones as long as compute(i) does not depend on the process (it must not use the ranks).
template <class KeyOf, class Compute>
std::vector<io::json::value> run_jobs_resumable(std::size_t n, std::size_t jobs, KeyOf&& key_of, const run_store& store,
                                                Compute&& compute, const resume_options& opt = {}) {
    using clock = std::chrono::steady_clock;
    const auto t0 = clock::now();
    train::communicator& comm = opt.comm ? *opt.comm : train::default_comm();
    const int rank = comm.rank(), ranks = comm.size();
    const bool root = rank == 0;
    std::vector<std::string> keys(n);
    std::set<std::string> seen;
    for (std::size_t i = 0; i < n; ++i) {
        keys[i] = std::string(key_of(i));
        run_store::check_key(keys[i]);
        VLAT_CHECK(seen.insert(keys[i]).second, "run_jobs_resumable: run key '" << keys[i] << "' given to two indices");
    }
    if (ranks > 1) {  // every rank must schedule the same runs
        std::uint64_t root_n = n;
        comm.broadcast_values(std::span(&root_n, 1), 0);
        VLAT_CHECK(root_n == n, "run_jobs_resumable: rank " << rank << " has " << n << " runs, rank 0 has " << root_n
                                                            << " (every rank must be started with the same arguments)");
    }
    std::vector<io::json::value> results(n);
    std::vector<std::size_t> missing;
    std::vector<std::uint8_t> have(n, 0);
    if (root) {
        for (std::size_t i = 0; i < n; ++i) {
            std::optional<io::json::value> r;
            if (!opt.fresh) r = store.load(keys[i]);
            if (r && opt.validate) {
                try {
                    opt.validate(*r);
                } catch (const std::exception& e) {
                    std::fprintf(stderr, "[%s] %s: unusable stored result (%s); it will be run again\n", opt.label.c_str(),
                                 store.path_of(keys[i]).c_str(), e.what());
                    r.reset();
                }
            }
            if (r) {
                results[i] = std::move(*r);
                have[i] = 1;
            } else {
                missing.push_back(i);
            }
        }
    }
    if (ranks > 1) {
        comm.broadcast_values(std::span(have), 0);
        missing.clear();
        for (std::size_t i = 0; i < n; ++i)
            if (!have[i]) missing.push_back(i);
    }
    const std::size_t resumed = n - missing.size();
    if (opt.progress && resumed && root)
        std::fprintf(stderr, "[%s] %zu/%zu runs resumed from %s\n", opt.label.c_str(), resumed, n, store.runs_dir().c_str());
    // This rank's share of the missing runs.
    std::vector<std::size_t> mine;
    std::vector<std::uint8_t> is_mine(n, 0);
    for (std::size_t j = 0; j < missing.size(); ++j)
        if (j % std::size_t(ranks) == std::size_t(rank)) {
            mine.push_back(missing[j]);
            is_mine[missing[j]] = 1;
        }
    const std::string tag = ranks > 1 ? opt.label + " rank " + std::to_string(rank) + "/" + std::to_string(ranks) : opt.label;
    const std::size_t shown_total = ranks > 1 ? mine.size() : n, shown_resumed = ranks > 1 ? 0 : resumed;
    std::mutex m;
    std::size_t done = 0;
    double computed_seconds = 0;
    std::vector<std::optional<clock::time_point>> running(mine.size());  // start of each call under way
    std::string failure;
    try {
        run_jobs(mine.size(), jobs, [&](std::size_t j) {
            const std::size_t i = mine[j];
            const auto t1 = clock::now();
            {
                std::lock_guard<std::mutex> lk(m);
                running[j] = t1;
            }
            io::json::value r = compute(i);
            const auto t2 = clock::now();
            store.save(keys[i], r);
            std::lock_guard<std::mutex> lk(m);
            running[j].reset();
            results[i] = std::move(r);
            ++done;
            computed_seconds += std::chrono::duration<double>(t2 - t1).count();
            if (opt.progress) {
                const std::size_t remaining = mine.size() - done;
                const double mean = computed_seconds / double(done);
                double work = double(remaining) * mean;
                for (const auto& start : running)
                    if (start) work -= std::min(mean, std::chrono::duration<double>(t2 - *start).count());
                const double eta = remaining ? work / double(std::min(jobs, remaining)) : 0;
                const double elapsed = std::chrono::duration<double>(clock::now() - t0).count();
                std::fprintf(stderr, "[%s] %zu/%zu runs done (%zu resumed), %s elapsed, ETA %s\n", tag.c_str(),
                             shown_resumed + done, shown_total, shown_resumed, format_duration(elapsed).c_str(),
                             format_duration(eta).c_str());
            }
        });
    } catch (const std::exception& e) {
        if (ranks == 1) throw;
        failure = e.what();
    }
    if (ranks == 1) return results;

    // Exchange: rank q sends {"error": message} or {"runs": [[index, result], ...]} (rank 0 also
    // the stored runs); every rank fills in the others' results.
    using io::json::value;
    std::string first_error;
    for (int q = 0; q < ranks; ++q) {
        std::string text;
        if (q == rank) {
            value doc = value::make_object();
            if (!failure.empty()) {
                doc.set("error", value::make_string(failure));
            } else {
                value runs = value::make_array();
                for (std::size_t i = 0; i < n; ++i) {
                    if (!is_mine[i] && !(root && have[i])) continue;
                    value pair = value::make_array();
                    pair.push_back(value::make_number(std::uint64_t(i)));
                    pair.push_back(results[i]);
                    runs.push_back(std::move(pair));
                }
                doc.set("runs", std::move(runs));
            }
            text = doc.dump();
        }
        text = detail::broadcast_text(comm, std::move(text), q);
        if (q == rank) continue;
        const value doc = io::json::parse(text);
        if (const value* err = doc.find("error")) {
            if (first_error.empty()) first_error = "rank " + std::to_string(q) + ": " + err->as_string();
            continue;
        }
        for (const value& pair : doc.at("runs").as_array()) {
            const std::size_t i = static_cast<std::size_t>(pair.as_array().at(0).as_u64());
            VLAT_CHECK(i < n, "run_jobs_resumable: rank " << q << " sent run index " << i << " of " << n);
            results[i] = pair.as_array().at(1);
            if (root && !have[i]) store.save(keys[i], results[i]);
        }
    }
    if (!failure.empty()) VLAT_CHECK(false, "run_jobs_resumable: rank " << rank << ": " << failure);
    VLAT_CHECK(first_error.empty(), "run_jobs_resumable: " << first_error);
    return results;
}

}  // namespace vlat::recipes
