// CSV log (append on resume, crash leftovers) and SVG plots (well-formed XML, point counts, ticks).
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "vlat/io/file.hpp"
#include "vlat/train/log_plot.hpp"

namespace {

struct temp_dir {
    std::string path;
    temp_dir() {
        std::string t = (std::filesystem::temp_directory_path() / "vlat_log_plot_XXXXXX").string();
        REQUIRE(::mkdtemp(t.data()) != nullptr);
        path = t;
    }
    ~temp_dir() {
        std::error_code ec;
        std::filesystem::remove_all(path, ec);
    }
};

std::string slurp(const std::string& p) {
    std::ifstream f(p, std::ios::binary);
    std::stringstream ss;
    ss << f.rdbuf();
    return ss.str();
}

std::size_t count_of(const std::string& s, const std::string& what) {
    std::size_t n = 0;
    for (auto p = s.find(what); p != std::string::npos; p = s.find(what, p + 1)) ++n;
    return n;
}

// A small XML checker: balanced, properly nested tags, quoted attributes, only the five
// predefined entities. Returns "" when well formed, else what is wrong. Collects every element's
// name and attributes on the way.
struct xml_element {
    std::string name;
    std::vector<std::pair<std::string, std::string>> attrs;
    std::string attr(const std::string& k) const {
        for (const auto& [a, v] : attrs)
            if (a == k) return v;
        return {};
    }
};
std::string check_xml(const std::string& s, std::vector<xml_element>& out) {
    std::vector<std::string> stack;
    std::size_t i = 0;
    auto check_text = [&](std::size_t a, std::size_t b) -> std::string {
        for (std::size_t k = a; k < b; ++k) {
            if (s[k] == '<' || s[k] == '>') return "stray angle bracket at " + std::to_string(k);
            if (s[k] == '&') {
                const auto semi = s.find(';', k);
                const std::string ent = s.substr(k, semi == std::string::npos ? 0 : semi - k + 1);
                if (ent != "&amp;" && ent != "&lt;" && ent != "&gt;" && ent != "&quot;" && ent != "&apos;") return "bad entity at " + std::to_string(k);
            }
        }
        return {};
    };
    if (s.rfind("<?xml", 0) == 0) i = s.find("?>") + 2;
    while (i < s.size()) {
        const auto lt = s.find('<', i);
        if (lt == std::string::npos) {
            if (auto e = check_text(i, s.size()); !e.empty()) return e;
            break;
        }
        if (auto e = check_text(i, lt); !e.empty()) return e;
        const auto gt = s.find('>', lt);
        if (gt == std::string::npos) return "unterminated tag";
        std::string tag = s.substr(lt + 1, gt - lt - 1);
        i = gt + 1;
        if (!tag.empty() && tag[0] == '/') {
            if (stack.empty() || stack.back() != tag.substr(1)) return "mismatched </" + tag.substr(1) + ">";
            stack.pop_back();
            continue;
        }
        const bool self_closing = !tag.empty() && tag.back() == '/';
        if (self_closing) tag.pop_back();
        xml_element el;
        std::size_t k = 0;
        while (k < tag.size() && tag[k] != ' ' && tag[k] != '\n') el.name += tag[k++];
        if (el.name.empty()) return "empty tag name";
        for (;;) {
            while (k < tag.size() && (tag[k] == ' ' || tag[k] == '\n')) ++k;
            if (k >= tag.size()) break;
            const auto eq = tag.find('=', k);
            if (eq == std::string::npos || eq + 1 >= tag.size() || tag[eq + 1] != '"') return "bad attribute in <" + el.name + ">";
            const auto close = tag.find('"', eq + 2);
            if (close == std::string::npos) return "unterminated attribute in <" + el.name + ">";
            el.attrs.emplace_back(tag.substr(k, eq - k), tag.substr(eq + 2, close - eq - 2));
            if (auto e = check_text(lt + 1 + eq + 2, lt + 1 + close); !e.empty()) return e;
            k = close + 1;
        }
        out.push_back(el);
        if (!self_closing) stack.push_back(el.name);
    }
    if (!stack.empty()) return "unclosed <" + stack.back() + ">";
    return {};
}
std::size_t point_count(const std::string& points) {
    std::size_t n = 0;
    std::istringstream is(points);
    for (std::string p; is >> p;) {
        const auto comma = p.find(',');
        if (comma == std::string::npos) return 0;
        const double x = std::stod(p.substr(0, comma)), y = std::stod(p.substr(comma + 1));
        if (!std::isfinite(x) || !std::isfinite(y)) return 0;
        ++n;
    }
    return n;
}

}  // namespace

TEST_CASE("csv_log: header once, flushed rows, empty cells for NaN", "[train][plot]") {
    temp_dir d;
    const std::string p = d.path + "/loss.csv";
    {
        vlat::train::csv_log log(p, {"loss", "acc"});
        log.log(1, std::vector<double>{0.5, NAN});
        log.log(2, std::map<std::string, double>{{"acc", 0.25}, {"loss", 0.125}});
        // Flushed: readable while the log is still open.
        CHECK(slurp(p) == "step,loss,acc\n1,0.5,\n2,0.125,0.25\n");
        CHECK_THROWS_WITH(log.log(2, std::vector<double>{1, 1}), Catch::Contains("not after the last logged step 2"));
        CHECK_THROWS_WITH(log.log(3, std::vector<double>{1}), Catch::Contains("row has 1 values, log has 2 columns"));
        CHECK_THROWS_WITH(log.log(3, std::map<std::string, double>{{"rmse", 1}}), Catch::Contains("'rmse' is not one of the columns"));
        log.log(3, std::vector<double>{0.1f, 1});
    }
    CHECK(slurp(p) == "step,loss,acc\n1,0.5,\n2,0.125,0.25\n3,0.100000001,1\n");  // %.9g: a float round-trips
    const auto t = vlat::train::read_csv(p);
    REQUIRE(t.rows.size() == 3);
    CHECK(std::isnan(t.rows[0][2]));
    CHECK(float(t.column("loss")[2]) == 0.1f);
    // Without resume the file starts over.
    vlat::train::csv_log again(p, {"loss", "acc"});
    CHECK(slurp(p) == "step,loss,acc\n");
}

TEST_CASE("csv_log: resume keeps rows up to the step, appends without a second header", "[train][plot]") {
    temp_dir d;
    const std::string p = d.path + "/loss.csv";
    {
        vlat::train::csv_log log(p, {"loss"});
        for (std::uint64_t s = 1; s <= 10; ++s) log.log(s * 10, std::vector<double>{double(s)});
    }
    // A run killed in the middle of a row leaves half a line.
    {
        std::ofstream f(p, std::ios::app | std::ios::binary);
        f << "110,1";
    }
    {
        vlat::train::csv_log log(p, {"loss"}, 60);  // resumed from the checkpoint of step 60
        CHECK(log.steps() == std::vector<std::uint64_t>{10, 20, 30, 40, 50, 60});
        CHECK(log.column("loss") == std::vector<double>{1, 2, 3, 4, 5, 6});
        log.log(70, std::vector<double>{70});
    }
    const std::string s = slurp(p);
    CHECK(count_of(s, "step,loss") == 1);
    CHECK(s == "step,loss\n10,1\n20,2\n30,3\n40,4\n50,5\n60,6\n70,70\n");
    // The half line is dropped even when the resume step is past it.
    {
        std::ofstream f(p, std::ios::app | std::ios::binary);
        f << "80,8";
    }
    {
        vlat::train::csv_log log(p, {"loss"}, 1000);
        CHECK(log.steps().back() == 70);
    }
    CHECK(slurp(p) == "step,loss\n10,1\n20,2\n30,3\n40,4\n50,5\n60,6\n70,70\n");
    // A log with other columns is not silently mixed.
    CHECK_THROWS_WITH(vlat::train::csv_log(p, {"loss", "acc"}, 60), Catch::Contains("header 'step,loss' does not match the columns 'step,loss,acc'"));
    CHECK(slurp(p) == "step,loss\n10,1\n20,2\n30,3\n40,4\n50,5\n60,6\n70,70\n");
    // Resuming with no file yet creates one.
    vlat::train::csv_log fresh(d.path + "/new.csv", {"loss"}, 5);
    CHECK(slurp(d.path + "/new.csv") == "step,loss\n");
}

TEST_CASE("nice_ticks and svg_plot: a series constant up to rounding ends (no endless tick loop)", "[train][plot]") {
    const double lo = 1.0 - 1e-16, hi = 1.0;
    REQUIRE(lo < hi);
    CHECK(vlat::train::nice_ticks(lo, hi) == std::vector<double>{lo, hi});
    vlat::train::plot_series s{"cka", {1, 2, 3}, {hi, lo, hi}, ""};
    const std::string svg = vlat::train::svg_plot({s});
    CHECK(svg.find("</svg>") != std::string::npos);
}

TEST_CASE("nice_ticks: 1-2-5 steps covering the range", "[train][plot]") {
    CHECK(vlat::train::nice_ticks(0, 1) == std::vector<double>{0, 0.2, 0.4, 0.6, 0.8, 1});
    CHECK(vlat::train::nice_ticks(0, 5000, 6) == std::vector<double>{0, 1000, 2000, 3000, 4000, 5000});
    CHECK(vlat::train::nice_ticks(-3, 7, 6) == std::vector<double>{-2, 0, 2, 4, 6});
    CHECK(vlat::train::nice_ticks(2, 2) == std::vector<double>{2});
    const auto t = vlat::train::nice_ticks(0.013, 0.0171, 5);
    REQUIRE(t.size() >= 3);
    for (double v : t) CHECK((v >= 0.013 && v <= 0.0171));
}

TEST_CASE("svg_plot: well-formed XML with one polyline per series and the finite points", "[train][plot]") {
    vlat::train::plot_series a{"train loss <raw> & co", {}, {}, ""}, b{"eval", {}, {}, "#000"};
    for (int i = 0; i < 50; ++i) {
        a.x.push_back(10.0 * i);
        a.y.push_back(1.0 / (1 + i));
    }
    a.y[7] = NAN;  // left out
    for (int i = 0; i < 5; ++i) {
        b.x.push_back(100.0 * i);
        b.y.push_back(0.5 / (1 + i));
    }
    vlat::train::plot_options o;
    o.title = "loss \"curve\"";
    o.y_label = "mse";
    o.smoothing = 0.8;
    for (const bool log_y : {false, true}) {
        o.log_y = log_y;
        if (log_y) b.y[2] = 0;  // not drawable on a log axis
        const std::string svg = vlat::train::svg_plot({a, b}, o);
        std::vector<xml_element> els;
        const std::string err = check_xml(svg, els);
        INFO(err);
        REQUIRE(err.empty());
        REQUIRE(!els.empty());
        CHECK(els[0].name == "svg");
        CHECK(els[0].attr("xmlns") == "http://www.w3.org/2000/svg");
        std::vector<std::size_t> data, smoothed;
        for (const auto& e : els) {
            if (e.name != "polyline") continue;
            if (e.attr("class") == "data") data.push_back(point_count(e.attr("points")));
            if (e.attr("class") == "smoothed") smoothed.push_back(point_count(e.attr("points")));
        }
        CHECK(data == std::vector<std::size_t>{49, log_y ? 4u : 5u});
        CHECK(count_of(svg, "<circle") == (log_y ? 4u : 5u));  // markers on the sparse series only
        CHECK(smoothed == data);
        CHECK(svg.find("train loss &lt;raw&gt; &amp; co") != std::string::npos);
        CHECK(svg.find("loss &quot;curve&quot;") != std::string::npos);
        CHECK(svg.find(log_y ? "mse (log)" : ">mse<") != std::string::npos);
        if (log_y) CHECK(svg.find(">0.1<") != std::string::npos);  // a decade tick
    }
    // Without smoothing there is no overlay; an empty series list is still a valid document.
    o.smoothing = 0;
    CHECK(count_of(vlat::train::svg_plot({a}, o), "class=\"smoothed\"") == 0);
    std::vector<xml_element> els;
    CHECK(check_xml(vlat::train::svg_plot({}, o), els).empty());
    CHECK_THROWS_WITH(vlat::train::svg_plot({vlat::train::plot_series{"bad", {1, 2}, {1}, ""}}, o), Catch::Contains("has 2 x and 1 y values"));
}

TEST_CASE("write_svg_plot: written atomically to its path", "[train][plot]") {
    temp_dir d;
    const std::string p = d.path + "/loss.svg";
    vlat::train::plot_series s{"loss", {0, 1, 2}, {3, 2, 1}, ""};
    vlat::train::write_svg_plot(p, {s});
    CHECK(slurp(p) == vlat::train::svg_plot({s}));
    std::size_t files = 0;
    for (const auto& e : std::filesystem::directory_iterator(d.path)) files += e.is_regular_file();
    CHECK(files == 1);  // no temporary left behind
}
