// vlat/train/log_plot.hpp -- a CSV metric log that survives a killed run, and SVG line plots.
//
// csv_log: header "step,<columns...>", one row per logged step, columns fixed at construction.
//   Every row is flushed to the OS as it is written, so a run killed at any point keeps all
//   complete rows; sync() also forces them to the disk (the trainer does before each
//   checkpoint). Cells are "%.9g" (a float round-trips exactly); NaN is an empty cell (a metric
//   not measured at that step). Reopened for a resumed run it keeps the rows with step <= the
//   resume step, drops later ones (and a half-written last line), checks the header and appends
//   without writing a second one.
// svg_plot: a self-contained SVG document (no scripts, no external resources) with one polyline
//   per series (with point markers when it has at most 40 points; a scatter series has markers
//   only), axes with 1-2-5 ticks, labels, title, legend, optional log-y and an optional smoothed
//   overlay (bias-corrected EMA, as TensorBoard's smoothing slider). Non-finite points, and points
//   <= 0 on a log axis, are left out. write_svg_plot writes it atomically (io/file.hpp).
#pragma once

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iterator>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <sys/stat.h>
#include <unistd.h>

#include "vlat/core/assert.hpp"
#include "vlat/io/file.hpp"
#include "vlat/train/progress.hpp"

namespace vlat::train {

// ---------------------------------------------------------------------------------------------
// CSV

struct csv_table {
    std::vector<std::string> header;           // all columns, "step" first for a csv_log file
    std::vector<std::vector<double>> rows;     // numeric cells; an empty cell is NaN
    std::vector<double> column(std::string_view name) const {
        const auto it = std::find(header.begin(), header.end(), name);
        VLAT_CHECK(it != header.end(), "csv_table: no column '" << name << "'");
        const auto k = static_cast<std::size_t>(it - header.begin());
        std::vector<double> out;
        out.reserve(rows.size());
        for (const auto& r : rows) out.push_back(r[k]);
        return out;
    }
};

namespace detail {
inline std::vector<std::string> split_csv_line(std::string_view line) {
    std::vector<std::string> cells;
    std::size_t start = 0;
    for (;;) {
        const auto comma = line.find(',', start);
        cells.emplace_back(line.substr(start, comma == std::string_view::npos ? std::string_view::npos : comma - start));
        if (comma == std::string_view::npos) break;
        start = comma + 1;
    }
    return cells;
}
inline double parse_csv_cell(const std::string& cell, const std::string& path, std::size_t line_no) {
    if (cell.empty()) return NAN;
    errno = 0;
    char* end = nullptr;
    const double v = std::strtod(cell.c_str(), &end);
    VLAT_CHECK(end && *end == '\0', path << ":" << line_no << ": cell '" << cell << "' is not a number");
    return v;
}
inline std::string join_csv(const std::vector<std::string>& cells) {
    std::string s;
    for (std::size_t i = 0; i < cells.size(); ++i) {
        if (i) s += ',';
        s += cells[i];
    }
    return s;
}
inline bool file_exists(const std::string& path) {
    struct stat st {};
    return ::stat(path.c_str(), &st) == 0;
}
}  // namespace detail

// Reads a numeric CSV with a header row (as csv_log writes). A last line without its newline
// (a write cut short) is ignored.
inline csv_table read_csv(const std::string& path) {
    const std::vector<std::byte> raw = io::read_file(path);
    const std::string_view text(reinterpret_cast<const char*>(raw.data()), raw.size());
    csv_table t;
    std::size_t pos = 0, line_no = 0;
    while (pos < text.size()) {
        const auto nl = text.find('\n', pos);
        if (nl == std::string_view::npos) break;  // incomplete last line
        const std::string_view line = text.substr(pos, nl - pos);
        pos = nl + 1;
        ++line_no;
        if (line_no == 1) {
            t.header = detail::split_csv_line(line);
            continue;
        }
        const auto cells = detail::split_csv_line(line);
        VLAT_CHECK(cells.size() == t.header.size(),
                   path << ":" << line_no << ": " << cells.size() << " cells, header has " << t.header.size());
        std::vector<double> row;
        for (const auto& c : cells) row.push_back(detail::parse_csv_cell(c, path, line_no));
        t.rows.push_back(std::move(row));
    }
    VLAT_CHECK(line_no > 0, path << ": no header row");
    return t;
}

class csv_log {
public:
    csv_log() = default;  // inactive: log() does nothing
    // Starts `path` afresh with the header "step,<columns>", or, with resume_step, keeps the
    // existing rows with step <= *resume_step and appends after them (a missing file is created).
    csv_log(std::string path, std::vector<std::string> columns, std::optional<std::uint64_t> resume_step = std::nullopt)
        : path_(std::move(path)), columns_(std::move(columns)) {
        VLAT_CHECK(!path_.empty(), "csv_log: empty path");
        std::vector<std::string> header{"step"};
        for (const auto& c : columns_) {
            VLAT_CHECK(!c.empty() && c.find_first_of(",\n\r\"") == std::string::npos,
                       "csv_log: column name '" << c << "' must be non-empty without commas, quotes or newlines");
            VLAT_CHECK(std::count(header.begin(), header.end(), c) == 0, "csv_log: duplicate column '" << c << "'");
            header.push_back(c);
        }
        const std::string header_line = detail::join_csv(header) + "\n";
        std::string keep = header_line;
        if (resume_step && detail::file_exists(path_)) {
            const std::vector<std::byte> raw = io::read_file(path_);
            const std::string_view text(reinterpret_cast<const char*>(raw.data()), raw.size());
            const auto nl = text.find('\n');
            const std::string_view first = text.substr(0, nl);
            VLAT_CHECK(nl != std::string_view::npos && first == std::string_view(header_line).substr(0, header_line.size() - 1),
                       "csv_log: " << path_ << ": header '" << first << "' does not match the columns '"
                                   << header_line.substr(0, header_line.size() - 1) << "'");
            std::size_t pos = nl + 1, line_no = 1;
            while (pos < text.size()) {
                const auto e = text.find('\n', pos);
                if (e == std::string_view::npos) break;  // half-written line of a killed run
                const std::string_view line = text.substr(pos, e - pos);
                ++line_no;
                const auto cells = detail::split_csv_line(line);
                VLAT_CHECK(cells.size() == header.size(),
                           "csv_log: " << path_ << ":" << line_no << ": " << cells.size() << " cells, header has " << header.size());
                char* end = nullptr;
                const std::uint64_t step = std::strtoull(cells[0].c_str(), &end, 10);
                VLAT_CHECK(!cells[0].empty() && end && *end == '\0', "csv_log: " << path_ << ":" << line_no << ": step '" << cells[0] << "' is not an integer");
                if (step > *resume_step) break;  // rows are in step order; later ones belong to the lost future
                std::vector<double> row;
                for (std::size_t k = 1; k < cells.size(); ++k) row.push_back(detail::parse_csv_cell(cells[k], path_, line_no));
                steps_.push_back(step);
                rows_.push_back(std::move(row));
                keep.append(line);
                keep += '\n';
                pos = e + 1;
            }
        }
        io::atomic_write_file(path_, std::span<const std::byte>(reinterpret_cast<const std::byte*>(keep.data()), keep.size()));
        f_ = std::fopen(path_.c_str(), "ab");
        VLAT_CHECK(f_, "csv_log: " << path_ << ": cannot open for appending: " << std::strerror(errno));
    }
    csv_log(const csv_log&) = delete;
    csv_log& operator=(const csv_log&) = delete;
    csv_log(csv_log&& o) noexcept { *this = std::move(o); }
    csv_log& operator=(csv_log&& o) noexcept {
        if (this != &o) {
            close();
            path_ = std::move(o.path_);
            columns_ = std::move(o.columns_);
            steps_ = std::move(o.steps_);
            rows_ = std::move(o.rows_);
            f_ = std::exchange(o.f_, nullptr);
        }
        return *this;
    }
    ~csv_log() { close(); }

    // One row; values in column order (NaN = empty cell). Flushed before returning.
    void log(std::uint64_t step, std::span<const double> values) {
        if (!f_) return;
        VLAT_CHECK(values.size() == columns_.size(), "csv_log: " << path_ << ": row has " << values.size() << " values, log has "
                                                                 << columns_.size() << " columns");
        VLAT_CHECK(steps_.empty() || step > steps_.back(),
                   "csv_log: " << path_ << ": step " << step << " is not after the last logged step " << steps_.back());
        std::string line = std::to_string(step);
        char buf[64];
        for (double v : values) {
            line += ',';
            if (std::isnan(v)) continue;
            std::snprintf(buf, sizeof buf, "%.9g", v);
            line += buf;
        }
        line += '\n';
        VLAT_CHECK(std::fputs(line.c_str(), f_) >= 0 && std::fflush(f_) == 0,
                   "csv_log: " << path_ << ": write failed: " << std::strerror(errno));
        steps_.push_back(step);
        rows_.emplace_back(values.begin(), values.end());
    }
    // Values by column name; a missing name is an empty cell, an unknown one an error.
    void log(std::uint64_t step, const std::map<std::string, double>& values) {
        if (!f_) return;
        std::vector<double> row(columns_.size(), NAN);
        for (const auto& [name, v] : values) {
            const auto it = std::find(columns_.begin(), columns_.end(), name);
            VLAT_CHECK(it != columns_.end(), "csv_log: " << path_ << ": '" << name << "' is not one of the columns declared up front");
            row[static_cast<std::size_t>(it - columns_.begin())] = v;
        }
        log(step, std::span<const double>(row));
    }

    // Forces the rows written so far to the disk (fsync), e.g. before a checkpoint that refers to them.
    void sync() {
        if (!f_) return;
        VLAT_CHECK(std::fflush(f_) == 0 && ::fsync(::fileno(f_)) == 0, "csv_log: " << path_ << ": sync failed: " << std::strerror(errno));
    }
    bool active() const noexcept { return f_ != nullptr; }
    const std::string& path() const noexcept { return path_; }
    const std::vector<std::string>& columns() const noexcept { return columns_; }
    // Every row of the file, the kept ones of a resumed log included.
    const std::vector<std::uint64_t>& steps() const noexcept { return steps_; }
    const std::vector<std::vector<double>>& rows() const noexcept { return rows_; }
    std::vector<double> column(std::string_view name) const {
        const auto it = std::find(columns_.begin(), columns_.end(), name);
        VLAT_CHECK(it != columns_.end(), "csv_log: no column '" << name << "'");
        const auto k = static_cast<std::size_t>(it - columns_.begin());
        std::vector<double> out;
        for (const auto& r : rows_) out.push_back(r[k]);
        return out;
    }

private:
    void close() noexcept {
        if (f_) std::fclose(f_);
        f_ = nullptr;
    }
    std::string path_;
    std::vector<std::string> columns_;
    std::vector<std::uint64_t> steps_;
    std::vector<std::vector<double>> rows_;
    std::FILE* f_ = nullptr;
};

// ---------------------------------------------------------------------------------------------
// SVG

struct plot_series {
    std::string name;
    std::vector<double> x, y;  // same length
    std::string color;         // CSS color; empty = the next of the tab10 palette
    bool scatter = false;      // markers only, no line (a 2-D projection, say)
};

struct plot_options {
    std::string title;
    std::string x_label = "step";
    std::string y_label;
    bool log_y = false;
    double smoothing = 0;  // EMA factor b in [0, 1) of the overlay; 0 = raw lines only
    int width = 720, height = 420;
};

// About `target` round ticks (1, 2 or 5 times a power of ten) covering [lo, hi].
inline std::vector<double> nice_ticks(double lo, double hi, std::size_t target = 6) {
    VLAT_CHECK(std::isfinite(lo) && std::isfinite(hi) && lo <= hi && target >= 2, "nice_ticks: bad range [" << lo << ", " << hi << "]");
    if (lo == hi) return {lo};
    // A span at the resolution of the values themselves (a constant series up to rounding, 1 - 1e-16
    // .. 1) has no round ticks in between: the tick counter below would pass 2^53 and stop
    // counting. Its two ends are the ticks.
    if (hi - lo <= 1e-12 * std::max(std::abs(lo), std::abs(hi))) return {lo, hi};
    const double raw = (hi - lo) / double(target - 1);
    const double mag = std::pow(10.0, std::floor(std::log10(raw)));
    const double r = raw / mag;
    const double m = r < 1.5 ? 1 : r < 3 ? 2 : r < 7 ? 5 : 10;
    const double step = m * mag;
    // k m / 10^-e for negative powers: one correctly rounded division gives 0.6, not 0.6000000000000001.
    const double inv = mag < 1 ? std::round(1 / mag) : 0;
    std::vector<double> t;
    for (double k = std::ceil(lo / step - 1e-9); k * step <= hi + 1e-9 * step; k += 1) t.push_back(inv > 0 ? k * m / inv : k * step);
    return t;
}

namespace detail {
inline std::string xml_escape(std::string_view s) {
    std::string o;
    for (char c : s) {
        switch (c) {
            case '&': o += "&amp;"; break;
            case '<': o += "&lt;"; break;
            case '>': o += "&gt;"; break;
            case '"': o += "&quot;"; break;
            case '\'': o += "&apos;"; break;
            default: o += c;
        }
    }
    return o;
}
inline std::string fmt2(double v) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.2f", v);
    return buf;
}
// Bias-corrected EMA of y (the first value is reproduced exactly).
inline std::vector<double> ema_smooth(const std::vector<double>& y, double b) {
    std::vector<double> out;
    double s = 0, w = 0;
    for (double v : y) {
        s = b * s + (1 - b) * v;
        w = b * w + (1 - b);
        out.push_back(s / w);
    }
    return out;
}
}  // namespace detail

inline std::string svg_plot(const std::vector<plot_series>& series, const plot_options& opt = {}) {
    static constexpr const char* palette[] = {"#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
                                              "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"};
    VLAT_CHECK(opt.width >= 200 && opt.height >= 150, "svg_plot: size " << opt.width << "x" << opt.height << " too small");
    VLAT_CHECK(opt.smoothing >= 0 && opt.smoothing < 1, "svg_plot: smoothing " << opt.smoothing << " outside [0, 1)");
    // The points that are drawn: finite, and > 0 on a log axis.
    struct kept {
        std::vector<double> x, y;
    };
    std::vector<kept> pts;
    double x0 = INFINITY, x1 = -INFINITY, y0 = INFINITY, y1 = -INFINITY;
    for (const auto& s : series) {
        VLAT_CHECK(s.x.size() == s.y.size(), "svg_plot: series '" << s.name << "' has " << s.x.size() << " x and " << s.y.size() << " y values");
        kept k;
        for (std::size_t i = 0; i < s.x.size(); ++i) {
            if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i]) || (opt.log_y && s.y[i] <= 0)) continue;
            k.x.push_back(s.x[i]);
            k.y.push_back(opt.log_y ? std::log10(s.y[i]) : s.y[i]);
            x0 = std::min(x0, s.x[i]);
            x1 = std::max(x1, s.x[i]);
            y0 = std::min(y0, k.y.back());
            y1 = std::max(y1, k.y.back());
        }
        pts.push_back(std::move(k));
    }
    if (!(x0 <= x1)) x0 = 0, x1 = 1, y0 = 0, y1 = 1;  // nothing to draw: an empty frame
    // A (near-)constant axis gets a unit-wide frame around its value.
    auto flat = [](double a, double b) { return b - a <= 1e-12 * std::max(std::abs(a), std::abs(b)); };
    if (flat(x0, x1)) x0 -= 0.5, x1 += 0.5;
    if (flat(y0, y1)) y0 -= 0.5, y1 += 0.5;
    const double pad = 0.04 * (y1 - y0);
    y0 -= pad;
    y1 += pad;

    const double W = opt.width, H = opt.height, L = 70, R = 20, T = opt.title.empty() ? 20 : 40, B = 50;
    const double pw = W - L - R, ph = H - T - B;
    auto px = [&](double x) { return L + (x - x0) / (x1 - x0) * pw; };
    auto py = [&](double y) { return T + ph - (y - y0) / (y1 - y0) * ph; };

    std::string o;
    o += "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n";
    o += "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" + std::to_string(opt.width) + "\" height=\"" + std::to_string(opt.height) +
         "\" viewBox=\"0 0 " + std::to_string(opt.width) + " " + std::to_string(opt.height) +
         "\" font-family=\"Helvetica, Arial, sans-serif\" font-size=\"12\">\n";
    o += "<rect x=\"0\" y=\"0\" width=\"" + std::to_string(opt.width) + "\" height=\"" + std::to_string(opt.height) + "\" fill=\"white\"/>\n";
    if (!opt.title.empty())
        o += "<text x=\"" + detail::fmt2(W / 2) + "\" y=\"24\" text-anchor=\"middle\" font-size=\"15\">" + detail::xml_escape(opt.title) + "</text>\n";

    // Ticks and grid.
    std::vector<std::pair<double, std::string>> yt;  // (axis value, label)
    if (opt.log_y) {
        const double d0 = std::floor(y0), d1 = std::ceil(y1);
        for (double d = d0; d <= d1; d += 1)
            for (double m : {1.0, 2.0, 5.0}) {
                const double v = d + std::log10(m);
                if (v >= y0 && v <= y1 && (m == 1.0 || d1 - d0 <= 2)) yt.emplace_back(v, format_number(std::pow(10.0, v), 3));
            }
        if (yt.size() < 2)  // less than a decade: linear ticks of the values, placed logarithmically
            for (double v : nice_ticks(std::pow(10.0, y0), std::pow(10.0, y1), 5))
                if (v > 0 && std::log10(v) >= y0 && std::log10(v) <= y1) yt.emplace_back(std::log10(v), format_number(v, 4));
    } else {
        for (double v : nice_ticks(y0, y1)) yt.emplace_back(v, format_number(v, 4));
    }
    o += "<g class=\"grid\" stroke=\"#e6e6e6\" stroke-width=\"1\">\n";
    const std::vector<double> xt = nice_ticks(x0, x1, 7);
    for (double v : xt)
        o += "<line x1=\"" + detail::fmt2(px(v)) + "\" y1=\"" + detail::fmt2(T) + "\" x2=\"" + detail::fmt2(px(v)) + "\" y2=\"" +
             detail::fmt2(T + ph) + "\"/>\n";
    for (const auto& [v, label] : yt)
        o += "<line x1=\"" + detail::fmt2(L) + "\" y1=\"" + detail::fmt2(py(v)) + "\" x2=\"" + detail::fmt2(L + pw) + "\" y2=\"" +
             detail::fmt2(py(v)) + "\"/>\n";
    o += "</g>\n";
    o += "<g class=\"ticks\" fill=\"#333\">\n";
    for (double v : xt)
        o += "<text x=\"" + detail::fmt2(px(v)) + "\" y=\"" + detail::fmt2(T + ph + 16) + "\" text-anchor=\"middle\">" +
             detail::xml_escape(format_number(v, 6)) + "</text>\n";
    for (const auto& [v, label] : yt)
        o += "<text x=\"" + detail::fmt2(L - 6) + "\" y=\"" + detail::fmt2(py(v) + 4) + "\" text-anchor=\"end\">" +
             detail::xml_escape(label) + "</text>\n";
    o += "</g>\n";
    o += "<rect class=\"frame\" x=\"" + detail::fmt2(L) + "\" y=\"" + detail::fmt2(T) + "\" width=\"" + detail::fmt2(pw) + "\" height=\"" +
         detail::fmt2(ph) + "\" fill=\"none\" stroke=\"#333\"/>\n";
    if (!opt.x_label.empty())
        o += "<text x=\"" + detail::fmt2(L + pw / 2) + "\" y=\"" + detail::fmt2(H - 12) + "\" text-anchor=\"middle\">" +
             detail::xml_escape(opt.x_label) + "</text>\n";
    if (!opt.y_label.empty())
        o += "<text transform=\"translate(16 " + detail::fmt2(T + ph / 2) + ") rotate(-90)\" text-anchor=\"middle\">" +
             detail::xml_escape(opt.y_label + (opt.log_y ? " (log)" : "")) + "</text>\n";

    // Data: one polyline per series (class "data"), the smoothed overlay on top (class "smoothed").
    auto polyline = [&](const std::vector<double>& x, const std::vector<double>& y, const std::string& color, const char* cls,
                        const char* extra) {
        std::string p = "<polyline class=\"" + std::string(cls) + "\" fill=\"none\" stroke=\"" + detail::xml_escape(color) +
                        "\" stroke-width=\"1.5\" stroke-linejoin=\"round\"" + extra + " points=\"";
        for (std::size_t i = 0; i < x.size(); ++i) {
            if (i) p += ' ';
            p += detail::fmt2(px(x[i]));
            p += ',';
            p += detail::fmt2(py(y[i]));
        }
        return p + "\"/>\n";
    };
    std::vector<std::string> colors;
    for (std::size_t s = 0; s < series.size(); ++s)
        colors.push_back(series[s].color.empty() ? std::string(palette[s % std::size(palette)]) : series[s].color);
    const bool smooth = opt.smoothing > 0;
    for (std::size_t s = 0; s < series.size(); ++s) {
        if (!series[s].scatter) o += polyline(pts[s].x, pts[s].y, colors[s], "data", smooth ? " stroke-opacity=\"0.3\"" : "");
        if (series[s].scatter || pts[s].x.size() <= 40) {  // sparse (an eval every k steps): mark the measured points
            o += "<g class=\"markers\" fill=\"" + detail::xml_escape(colors[s]) + "\">";
            for (std::size_t i = 0; i < pts[s].x.size(); ++i)
                o += "<circle cx=\"" + detail::fmt2(px(pts[s].x[i])) + "\" cy=\"" + detail::fmt2(py(pts[s].y[i])) + "\" r=\"2.5\"/>";
            o += "</g>\n";
        }
    }
    if (smooth)
        for (std::size_t s = 0; s < series.size(); ++s) {
            // Smooth the values themselves, then map (on a log axis the EMA is of the raw values).
            std::vector<double> v = pts[s].y;
            if (opt.log_y)
                for (double& e : v) e = std::pow(10.0, e);
            v = detail::ema_smooth(v, opt.smoothing);
            if (opt.log_y)
                for (double& e : v) e = std::log10(e);
            o += polyline(pts[s].x, v, colors[s], "smoothed", "");
        }

    // Legend, top right inside the frame.
    if (!series.empty()) {
        std::size_t longest = 0;
        for (const auto& s : series) longest = std::max(longest, s.name.size());
        const double lw = 36 + 7.0 * double(longest), lh = 18.0 * double(series.size()) + 8;
        const double lx = L + pw - lw - 8, ly = T + 8;
        o += "<g class=\"legend\">\n<rect x=\"" + detail::fmt2(lx) + "\" y=\"" + detail::fmt2(ly) + "\" width=\"" + detail::fmt2(lw) +
             "\" height=\"" + detail::fmt2(lh) + "\" fill=\"white\" fill-opacity=\"0.85\" stroke=\"#bbb\"/>\n";
        for (std::size_t s = 0; s < series.size(); ++s) {
            const double yy = ly + 14 + 18.0 * double(s);
            o += "<line x1=\"" + detail::fmt2(lx + 6) + "\" y1=\"" + detail::fmt2(yy - 4) + "\" x2=\"" + detail::fmt2(lx + 26) + "\" y2=\"" +
                 detail::fmt2(yy - 4) + "\" stroke=\"" + detail::xml_escape(colors[s]) + "\" stroke-width=\"2\"/>\n";
            o += "<text x=\"" + detail::fmt2(lx + 30) + "\" y=\"" + detail::fmt2(yy) + "\">" + detail::xml_escape(series[s].name) + "</text>\n";
        }
        o += "</g>\n";
    }
    o += "</svg>\n";
    return o;
}

// svg_plot written atomically to `path`.
inline void write_svg_plot(const std::string& path, const std::vector<plot_series>& series, const plot_options& opt = {}) {
    const std::string doc = svg_plot(series, opt);
    io::atomic_write_file(path, std::span<const std::byte>(reinterpret_cast<const std::byte*>(doc.data()), doc.size()));
}

}  // namespace vlat::train
