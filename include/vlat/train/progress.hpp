// vlat/train/progress.hpp -- a training progress bar for a FILE* (stderr by default).
//
// On a terminal it redraws one line in place ('\r', then erase to end of line):
//   [#####.....] 1234/5000 24.7 it/s loss 0.0412 lr 2.9e-4 acc 0.91 ETA 02:31 elapsed 00:50
// Anywhere else (a log file, a pipe, CI) it prints the same text as plain lines, at most one per
// `every_percent` of the run or per `every_seconds`, plus the last one, so a log of a long run
// stays a few dozen lines long (the first update also prints, so a started run shows at once). The loss shown is an exponential moving average with bias
// correction (as Adam's moments): s_n = b s_{n-1} + (1 - b) loss_n, shown as s_n / (1 - b^n).
// The pieces are pure functions (format_eta, format_line) and the clock and the terminal decision
// are options, so the output is testable.
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include <unistd.h>

#include "vlat/core/assert.hpp"

namespace vlat::train {

// Seconds as "mm:ss" below one hour, "h:mm:ss" from one hour on (rounded to whole seconds);
// "--:--" for a negative or non-finite value (an ETA not known yet).
inline std::string format_eta(double seconds) {
    if (!std::isfinite(seconds) || seconds < 0) return "--:--";
    const auto total = static_cast<std::uint64_t>(std::llround(seconds));
    const std::uint64_t h = total / 3600, m = total / 60 % 60, s = total % 60;
    char buf[48];
    if (h > 0)
        std::snprintf(buf, sizeof buf, "%llu:%02llu:%02llu", static_cast<unsigned long long>(h), static_cast<unsigned long long>(m),
                      static_cast<unsigned long long>(s));
    else
        std::snprintf(buf, sizeof buf, "%02llu:%02llu", static_cast<unsigned long long>(m), static_cast<unsigned long long>(s));
    return buf;
}

// A number in a short form: 4 significant digits, exponent without leading zeros or '+'
// ("0.0412", "2.9e-4" with digits = 2, "1.235e5"); "nan" / "inf" / "-inf" for the others.
inline std::string format_number(double v, int digits = 4) {
    if (std::isnan(v)) return "nan";
    if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.*g", digits, v);
    std::string s = buf;
    const auto e = s.find('e');
    if (e == std::string::npos) return s;
    std::string mant = s.substr(0, e), ex = s.substr(e + 1);
    const bool neg = !ex.empty() && ex[0] == '-';
    if (!ex.empty() && (ex[0] == '-' || ex[0] == '+')) ex.erase(0, 1);
    while (ex.size() > 1 && ex[0] == '0') ex.erase(0, 1);
    return mant + "e" + (neg ? "-" : "") + ex;
}

// Everything one progress line shows.
struct progress_state {
    std::uint64_t done = 0;   // completed steps
    std::uint64_t total = 0;  // steps of the whole run
    double elapsed = 0;       // seconds since the bar started
    double rate = 0;          // steps per second (<= 0: not known yet)
    double loss = NAN;        // smoothed loss (NaN: not shown)
    double lr = NAN;          // learning rate (NaN: not shown)
    std::vector<std::pair<std::string, double>> fields;  // extra "name value" pairs, in order
    std::uint64_t first = 0;  // step the bar started at (a resumed run): ETA counts from here
};

// "[#####.....] 1234/5000 24.7 it/s loss 0.0412 lr 2.9e-4 <fields> ETA 02:31 elapsed 00:50"
// bar_width = 0 drops the bar; slow runs show "s/it" instead of "it/s".
inline std::string format_line(const progress_state& s, std::size_t bar_width = 10) {
    std::string out;
    if (bar_width > 0) {
        const double frac = s.total ? std::min(1.0, double(s.done) / double(s.total)) : 0.0;
        const auto filled = static_cast<std::size_t>(frac * double(bar_width));
        out += '[';
        out.append(filled, '#');
        out.append(bar_width - filled, '.');
        out += "] ";
    }
    out += std::to_string(s.done) + "/" + std::to_string(s.total);
    char buf[64];
    if (s.rate > 0) {
        if (s.rate >= 1)
            std::snprintf(buf, sizeof buf, " %.1f it/s", s.rate);
        else
            std::snprintf(buf, sizeof buf, " %.1f s/it", 1.0 / s.rate);
        out += buf;
    }
    if (!std::isnan(s.loss)) out += " loss " + format_number(s.loss);
    if (!std::isnan(s.lr)) out += " lr " + format_number(s.lr, 2);
    for (const auto& [name, v] : s.fields) out += " " + name + " " + format_number(v);
    const double eta = s.rate > 0 && s.done >= s.first ? double(s.total - std::min(s.total, s.done)) / s.rate : -1.0;
    out += " ETA " + format_eta(s.done >= s.total ? 0.0 : eta);
    out += " elapsed " + format_eta(s.elapsed);
    return out;
}

struct progress_options {
    std::FILE* stream = stderr;
    enum class tty_mode { detect, terminal, plain };
    tty_mode tty = tty_mode::detect;  // detect: isatty(fileno(stream))
    double every_percent = 10;        // plain mode: a line per this much of the run ...
    double every_seconds = 60;        // ... or per this many seconds, whichever comes first
    double redraw_seconds = 0.1;      // terminal mode: at most this often
    double loss_smoothing = 0.98;     // b of the loss EMA, in [0, 1); 0 shows the last loss
    std::size_t bar_width = 10;       // terminal mode; plain lines have no bar
    std::function<double()> clock;    // seconds, monotonic; empty = std::chrono::steady_clock
};

class progress_bar {
public:
    // total steps; `first` = the step a resumed run starts at (rate and ETA count from there).
    explicit progress_bar(std::uint64_t total, progress_options opt = {}, std::uint64_t first = 0)
        : opt_(std::move(opt)), total_(total), first_(first), done_(first), last_done_(first) {
        VLAT_CHECK(opt_.loss_smoothing >= 0 && opt_.loss_smoothing < 1,
                   "progress_bar: loss_smoothing " << opt_.loss_smoothing << " outside [0, 1)");
        VLAT_CHECK(opt_.every_percent > 0 && opt_.every_seconds > 0, "progress_bar: every_percent and every_seconds must be > 0");
        if (!opt_.clock) {
            opt_.clock = [] {
                return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
            };
        }
        terminal_ = opt_.tty == progress_options::tty_mode::terminal ||
                    (opt_.tty == progress_options::tty_mode::detect && opt_.stream && ::isatty(::fileno(opt_.stream)));
        t0_ = last_print_t_ = opt_.clock();
    }
    progress_bar(const progress_bar&) = delete;
    progress_bar& operator=(const progress_bar&) = delete;
    ~progress_bar() {
        if (!finished_) finish();
    }

    // After step `done` (completed steps) with that step's loss and learning rate (NaN: none).
    void update(std::uint64_t done, double loss, double lr = NAN) {
        done_ = done;
        if (std::isfinite(loss)) {
            ++n_loss_;
            ema_ = opt_.loss_smoothing * ema_ + (1 - opt_.loss_smoothing) * loss;
        }
        lr_ = lr;
        const double now = opt_.clock();
        const bool last = done >= total_;
        if (terminal_) {
            if (last || now - last_print_t_ >= opt_.redraw_seconds || lines_ == 0) draw(now);
        } else {
            const double pct = total_ ? 100.0 * double(done - std::min(done, last_done_)) / double(total_) : 100.0;
            if (last || lines_ == 0 || pct >= opt_.every_percent || now - last_print_t_ >= opt_.every_seconds) draw(now);
        }
    }
    // A persistent extra field (an eval metric), shown from the next line on; same name replaces.
    void set_field(const std::string& name, double value) {
        for (auto& f : fields_)
            if (f.first == name) {
                f.second = value;
                return;
            }
        fields_.emplace_back(name, value);
    }
    // Prints the final state (if not printed yet) and ends the terminal line.
    void finish() {
        if (finished_) return;
        finished_ = true;
        if (!opt_.stream) return;
        if (printed_done_ != done_ || lines_ == 0) draw(opt_.clock());
        if (terminal_) {
            std::fputc('\n', opt_.stream);
            std::fflush(opt_.stream);
        }
    }

    progress_state state() const { return state_at(opt_.clock()); }
    bool terminal() const noexcept { return terminal_; }
    std::size_t lines_written() const noexcept { return lines_; }  // plain lines or redraws
    double smoothed_loss() const noexcept {
        return n_loss_ ? ema_ / (1 - std::pow(opt_.loss_smoothing, double(n_loss_))) : NAN;
    }

private:
    progress_state state_at(double now) const {
        progress_state s;
        s.done = done_;
        s.total = total_;
        s.first = first_;
        s.elapsed = now - t0_;
        s.rate = s.elapsed > 0 && done_ > first_ ? double(done_ - first_) / s.elapsed : 0.0;
        s.loss = smoothed_loss();
        s.lr = lr_;
        s.fields = fields_;
        return s;
    }
    void draw(double now) {
        last_print_t_ = now;
        last_done_ = done_;
        printed_done_ = done_;
        ++lines_;
        if (!opt_.stream) return;
        if (terminal_) {
            std::fprintf(opt_.stream, "\r%s\033[K", format_line(state_at(now), opt_.bar_width).c_str());
        } else {
            std::fprintf(opt_.stream, "%s\n", format_line(state_at(now), 0).c_str());
        }
        std::fflush(opt_.stream);
    }

    progress_options opt_;
    std::uint64_t total_, first_, done_ = 0, last_done_ = 0, printed_done_ = ~std::uint64_t{0};
    double t0_ = 0, last_print_t_ = 0, ema_ = 0, lr_ = NAN;
    std::uint64_t n_loss_ = 0;
    std::vector<std::pair<std::string, double>> fields_;
    std::size_t lines_ = 0;
    bool terminal_ = false, finished_ = false;
};

}  // namespace vlat::train
