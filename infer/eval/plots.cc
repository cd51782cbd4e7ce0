#include "infer/eval/plots.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"

namespace rim::eval {
namespace {

namespace fs = std::filesystem;

// One colour per pipeline (the names the backends have), then a fallback palette.
std::string PipelineColour(const std::string& title, size_t index) {
  if (title == "sift") return "#1f77b4";
  if (title == "separate") return "#2ca02c";
  if (title == "rim") return "#d62728";
  static const char* fallback[] = {"#9467bd", "#8c564b", "#e377c2",
                                   "#7f7f7f", "#bcbd22", "#17becf"};
  return fallback[index % (sizeof(fallback) / sizeof(fallback[0]))];
}

// The colour mixed with white (fraction of white in [0, 1]).
std::string Lighter(const std::string& hex, double white) {
  unsigned r = 0, g = 0, b = 0;
  std::sscanf(hex.c_str(), "#%02x%02x%02x", &r, &g, &b);
  auto mix = [&](unsigned c) { return unsigned(std::lround(c + (255 - c) * white)); };
  char buf[8];
  std::snprintf(buf, sizeof(buf), "#%02x%02x%02x", mix(r), mix(g), mix(b));
  return buf;
}

// A gnuplot string literal (double quotes: a line break becomes \\n).
std::string Quote(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '\n') {
      out += "\\n";  // gnuplot turns it back into a line break
      continue;
    }
    if (c == '"' || c == '\\') out += '\\';
    out += c;
  }
  return out + "\"";
}

// A shell word.
std::string ShellQuote(const std::string& s) {
  std::string out = "'";
  for (char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

std::string Fmt(double v, const char* fmt = "%.6g") {
  if (!std::isfinite(v)) return "NaN";
  char buf[64];
  std::snprintf(buf, sizeof(buf), fmt, v);
  return buf;
}

// "#rrggbb" as the integer gnuplot's `lc rgb variable` reads from a data column.
std::string RgbNumber(const std::string& hex) {
  return std::to_string(std::stoul(hex.substr(1), nullptr, 16));
}

std::string Radius(double r) { return Fmt(r, "%g") + " m"; }

// The header every figure shares: terminal, output, fonts.
std::string Header(const std::string& png, int width, int height) {
  std::ostringstream s;
  s << "# Written by rim eval (infer/eval/plots.cc); run: gnuplot <this file>\n"
    << "set terminal pngcairo size " << width << "," << height
    << " noenhanced font \"DejaVu Sans,11\" notransparent\n"
    << "set output " << Quote(png) << "\n"
    << "set encoding utf8\n"
    << "set style fill solid 1.0 border -1\n"
    << "set grid ytics lc rgb \"#dddddd\" lt 1\n"
    << "set border 3\nset tics nomirror\n";
  return s.str();
}

}  // namespace

namespace {

std::string GnuplotProgram() {
  const char* env = std::getenv("RIM_GNUPLOT");
  return env && *env ? env : "gnuplot";
}

}  // namespace

bool GnuplotAvailable() {
  const std::string cmd =
      "printf 'set terminal pngcairo\\n' | " + ShellQuote(GnuplotProgram()) + " >/dev/null 2>&1";
  return std::system(cmd.c_str()) == 0;
}

void RunGnuplot(const std::string& script) {
  const std::string err = script + ".stderr";
  const std::string cmd =
      ShellQuote(GnuplotProgram()) + " " + ShellQuote(script) + " 2>" + ShellQuote(err);
  const int rc = std::system(cmd.c_str());
  std::string message;
  if (fs::exists(err)) {
    message = ReadFileToString(err);
    fs::remove(err);
  }
  RIM_CHECK_EQ(rc, 0) << "gnuplot failed on " << script << " (exit status " << rc
                      << "): " << message;
}

std::string RecallFigureScript(const std::vector<EvalReport>& reports, const std::string& png) {
  RIM_CHECK(!reports.empty()) << "recall figure: no pipelines";
  const RecallOptions& ro = reports.front().recall;
  const size_t panels = 2 * ro.radii_m.size(), bars = 2 * reports.size();
  const int cols = int(std::min<size_t>(2, ro.radii_m.size()));
  const int rows = int((panels + cols - 1) / cols);
  std::ostringstream s;
  s << Header(png, 620 * cols, 380 * rows + 110);
  // One datablock per panel: x, value, colour, label.
  const double width = 0.8 / bars;
  int panel = 0;
  for (bool xy : {true, false}) {
    for (double r : ro.radii_m) {
      s << "$panel" << panel++ << " << EOD\n";
      for (size_t c = 0; c < ro.ks.size(); ++c) {
        for (size_t p = 0; p < reports.size(); ++p) {
          for (int reranked = 0; reranked < 2; ++reranked) {
            const RecallTable& t =
                reranked ? reports[p].metrics.reranked : reports[p].metrics.retrieval;
            const auto it = t.find(RecallKey(ro.ks[c], r, xy));
            const double v = it == t.end() ? NAN : 100.0 * it->second;
            const size_t b = 2 * p + size_t(reranked);
            const std::string colour = PipelineColour(reports[p].title, p);
            s << Fmt(double(c) - 0.4 + width * (double(b) + 0.5)) << " " << Fmt(v) << " "
              << RgbNumber(reranked ? colour : Lighter(colour, 0.55)) << " "
              << Quote(Fmt(v, "%.1f")) << "\n";
          }
        }
      }
      s << "EOD\n";
    }
  }
  // The panels leave the top 14 % of the canvas to the title and the one legend.
  s << "set multiplot layout " << rows << "," << cols << " title "
    << Quote("Recall@K (%): retrieval order (light) vs after re-ranking (dark)" +
             (reports.front().top_k > 0
                  ? ", Top-K = " + std::to_string(reports.front().top_k) + " re-ranked"
                  : ""))
    << " font \",14\" margins 0.07,0.98,0.06,0.86 spacing 0.07,0.1\n";
  s << "set yrange [0:118]\nset ytics 0,20,100\nset ylabel \"recall (%)\"\n";
  s << "set xrange [-0.5:" << Fmt(ro.ks.size() - 0.5) << "]\nset xtics (";
  for (size_t c = 0; c < ro.ks.size(); ++c)
    s << (c ? ", " : "") << Quote("R@" + std::to_string(ro.ks[c])) << " " << c;
  s << ")\nset boxwidth " << Fmt(width * 0.92) << " absolute\n";
  s << "set key at screen 0.5,0.925 center center horizontal Left reverse samplen 1.5 width 2\n";
  // One label per bar, vertical above it, so that neighbours never overlap.
  const std::string label_font = "\",8\" rotate by 90 left offset 0,0.25";
  panel = 0;
  for (bool xy : {true, false}) {
    for (double r : ro.radii_m) {
      if (panel == 1) s << "unset key\n";  // the legend once, at the top
      s << "set title " << Quote(std::string(xy ? "XY" : "3D") + " distance, radius " + Radius(r))
        << "\n";
      s << "plot $panel" << panel << " using 1:2:3 with boxes lc rgb variable notitle, \\\n"
        << "     $panel" << panel << " using 1:2:4 with labels font " << label_font << " notitle";
      // The legend entries (shown by the first panel only), in the bars' order.
      for (size_t p = 0; p < reports.size(); ++p) {
        const std::string colour = PipelineColour(reports[p].title, p);
        s << ", \\\n     NaN with boxes lc rgb " << Quote(Lighter(colour, 0.55)) << " title "
          << Quote(reports[p].title + " retrieval") << ", \\\n     NaN with boxes lc rgb "
          << Quote(colour) << " title " << Quote(reports[p].title + " re-ranked");
      }
      s << "\n";
      ++panel;
    }
  }
  s << "unset multiplot\n";
  return s.str();
}

std::string LatencyFigureScript(const std::vector<EvalReport>& reports, const std::string& png) {
  std::vector<int> ks;
  for (const auto& r : reports)
    for (const auto& l : r.latency)
      if (std::find(ks.begin(), ks.end(), l.k) == ks.end()) ks.push_back(l.k);
  RIM_CHECK(!ks.empty()) << "latency figure: no latency runs";
  std::sort(ks.begin(), ks.end());
  struct Stage {
    const char* name;
    const char* colour;
  };
  const Stage stages[] = {{"input preparation (resize)", "#c7c7c7"},
                          {"encoding", "#4e79a7"},
                          {"gallery search", "#f28e2b"},
                          {"matching", "#59a14f"},
                          {"USAC-MAGSAC", "#b07aa1"},
                          {"PnP", "#e15759"}};
  const size_t n = reports.size();
  const double width = std::min(0.8 / n, 0.3);
  std::ostringstream s;
  s << Header(png, std::max<int>(1000, int(ks.size() * n) * 120 + 200), 640);
  // Segments: x, y, xlow, xhigh, ylow, yhigh, colour. Marks: x, paper figure. Labels: x, top, text.
  std::ostringstream seg, mark, text, tics;
  double top = 0;
  for (size_t c = 0; c < ks.size(); ++c) {
    for (size_t p = 0; p < n; ++p) {
      const double x = double(c) - 0.4 + (0.8 / n) * (double(p) + 0.5);
      tics << (tics.tellp() > 0 ? ", " : "") << Quote(reports[p].title) << " " << Fmt(x);
      const LatencySummary* l = nullptr;
      for (const auto& run : reports[p].latency)
        if (run.k == ks[c]) l = &run;
      if (!l) continue;
      const StageLatency& m = l->median;
      const double v[] = {m.preprocess,   std::max(0.0, m.encode - m.preprocess),
                          m.retrieval,    m.matching,
                          m.verification, m.pnp};
      double y = 0;
      for (size_t st = 0; st < 6; ++st) {
        if (!std::isfinite(v[st]) || v[st] <= 0) continue;
        seg << Fmt(x) << " " << Fmt(y + v[st] / 2) << " " << Fmt(x - width / 2) << " "
            << Fmt(x + width / 2) << " " << Fmt(y) << " " << Fmt(y + v[st]) << " "
            << RgbNumber(stages[st].colour) << "\n";
        y += v[st];
      }
      top = std::max(top, y);
      std::string label = Fmt(y, y >= 100 ? "%.0f" : "%.1f");
      if (std::isfinite(l->paper_mean)) {
        mark << Fmt(x) << " " << Fmt(l->paper_mean) << "\n";
        top = std::max(top, l->paper_mean);
        label += "\npaper " + Fmt(l->paper_mean, l->paper_mean >= 100 ? "%.0f" : "%.1f");
      }
      text << Fmt(x) << " " << Fmt(std::max(y, std::isfinite(l->paper_mean) ? l->paper_mean : 0.0))
           << " " << Quote(label) << "\n";
    }
  }
  s << "$segments << EOD\n"
    << seg.str() << "EOD\n$paper << EOD\n"
    << mark.str() << "EOD\n$totals << EOD\n"
    << text.str() << "EOD\n";
  s << "set label 100 " << Quote("Per-query latency (ms): stage medians stacked per pipeline and K")
    << " at screen 0.5,0.965 center font \",14\"\n"
    << "set label 101 "
    << Quote(
           "paper protocol: the mean of encoding without resize + search + matching + USAC-MAGSAC, "
           "no PnP; "
           "above each bar: stacked total and paper figure")
    << " at screen 0.5,0.925 center font \",10\"\n"
    << "set ylabel \"milliseconds\"\nset yrange [0:" << Fmt(top > 0 ? top * 1.22 : 1) << "]\n"
    << "set xrange [-0.5:" << Fmt(ks.size() - 0.5) << "]\nset xtics (" << tics.str() << ")\n"
    << "set bmargin 6\nset tmargin 8\n"
    << "set key at screen 0.5,0.855 center center horizontal maxcols 4 Left reverse samplen 1.5 "
       "width 1\n";
  for (size_t c = 0; c < ks.size(); ++c)
    s << "set label " << c + 1 << " " << Quote("K = " + std::to_string(ks[c])) << " at first " << c
      << ", graph -0.11 center font \",12\"\n";
  s << "plot $segments using 1:2:3:4:5:6:7 with boxxyerror lc rgb variable notitle";
  for (int st = 0; st < 6; ++st)
    s << ", \\\n     NaN with boxes lc rgb " << Quote(stages[st].colour) << " title "
      << Quote(stages[st].name);
  s << ", \\\n     $paper using 1:2 with points pt 9 ps 1.6 lc rgb \"black\" title "
    << Quote("paper protocol (mean)")
    << ", \\\n     $totals using 1:2:3 with labels offset 0,1.6 font \",9\" notitle\n";
  return s.str();
}

std::string ErrorCdfFigureScript(const std::vector<EvalReport>& reports, const std::string& png) {
  RIM_CHECK(!reports.empty()) << "error CDF figure: no pipelines";
  std::ostringstream s;
  s << Header(png, 1300, 520);
  double lo = 1e9, hi = 0;
  for (const auto& r : reports)
    for (const auto* e :
         {&r.metrics.errors_3d_m, &r.metrics.errors_xy_m, &r.metrics.errors_rotation_deg})
      for (double v : *e) {
        if (!std::isfinite(v)) continue;
        lo = std::min(lo, std::max(v, 1e-3));
        hi = std::max(hi, v);
      }
  const double x0 = std::pow(10.0, std::floor(std::log10(std::max(1e-3, std::min(lo, 0.1)))));
  const double x1 = std::pow(10.0, std::ceil(std::log10(std::max(hi, 100.0))));
  // A step curve from 0 % at the axis start, up by 1/queries at each error, flat to the axis end.
  auto block = [&](const std::string& name, std::vector<double> e, int queries) {
    std::sort(e.begin(), e.end());
    s << "$" << name << " << EOD\n" << Fmt(x0) << " 0\n";
    double y = 0;
    for (size_t i = 0; i < e.size(); ++i) {
      y = 100.0 * double(i + 1) / std::max(1, queries);
      s << Fmt(std::max(e[i], x0)) << " " << Fmt(y) << "\n";
    }
    s << Fmt(x1) << " " << Fmt(y) << "\nEOD\n";
    return !e.empty();
  };
  std::vector<std::array<bool, 3>> has(reports.size());
  for (size_t p = 0; p < reports.size(); ++p) {
    const auto& m = reports[p].metrics;
    has[p][0] = block("t3d" + std::to_string(p), m.errors_3d_m, m.queries);
    has[p][1] = block("txy" + std::to_string(p), m.errors_xy_m, m.queries);
    has[p][2] = block("rot" + std::to_string(p), m.errors_rotation_deg, m.queries);
  }
  s << "set multiplot layout 1,2 title "
    << Quote("Pose error CDF over all queries (failures never reach 100 %)") << " font \",14\"\n"
    << "set logscale x\nset xrange [" << Fmt(x0) << ":" << Fmt(x1) << "]\nset format x \"%g\"\n"
    << "set yrange [0:100]\nset ylabel \"queries within the error (%)\"\nset grid xtics ytics lc "
       "rgb \"#dddddd\"\n"
    << "set key left top Left reverse samplen 2.5\n";
  for (int panel = 0; panel < 2; ++panel) {
    s << "unset arrow\n";
    for (double t : panel == 0 ? std::vector<double>{3, 5, 25, 50} : std::vector<double>{3, 5})
      s << "set arrow from " << Fmt(t) << ",0 to " << Fmt(t)
        << ",100 nohead dt 3 lc rgb \"#999999\"\n";
    s << "set title "
      << Quote(panel == 0 ? "translation error (dotted: 3, 5, 25, 50 m)"
                          : "rotation error (dotted: 3, 5°)")
      << "\nset xlabel " << Quote(panel == 0 ? "metres (log)" : "degrees (log)") << "\nplot ";
    bool first = true;
    for (size_t p = 0; p < reports.size(); ++p) {
      const std::string colour = PipelineColour(reports[p].title, p), id = std::to_string(p);
      auto line = [&](const std::string& block_name, bool present, const std::string& title,
                      int dash) {
        s << (first ? "" : ", \\\n     ");
        first = false;
        if (present)
          s << "$" << block_name << " using 1:2 with steps lw 2 dt " << dash << " lc rgb "
            << Quote(colour) << " title " << Quote(title);
        else
          s << "NaN with lines lw 2 dt " << dash << " lc rgb " << Quote(colour) << " title "
            << Quote(title + " (no finite pose)");
      };
      if (panel == 0) {
        line("t3d" + id, has[p][0], reports[p].title + " 3D", 1);
        line("txy" + id, has[p][1], reports[p].title + " XY", 2);
      } else {
        line("rot" + id, has[p][2], reports[p].title, 1);
      }
    }
    s << "\n";
  }
  s << "unset multiplot\n";
  return s.str();
}

std::string ConfidenceFigureScript(const std::vector<EvalReport>& reports, const std::string& png) {
  RIM_CHECK(!reports.empty()) << "confidence figure: no pipelines";
  std::ostringstream s;
  s << Header(png, 1300, 520);
  std::vector<std::string> curves, bins;  // plot clauses
  static const char* kDash[] = {"1", "2", "3"};
  for (size_t p = 0; p < reports.size(); ++p) {
    const auto& c = reports[p].confidence;
    if (!c.present()) continue;
    for (size_t i = 0; i < c.rows.size(); ++i) {
      const auto& row = c.rows[i];
      const std::string name = "pc" + std::to_string(p) + "_" + std::to_string(i);
      s << "$" << name << " << EOD\n";
      for (size_t k = 0; k < row.coverage.size(); ++k)
        s << Fmt(100.0 * row.coverage[k]) << " " << Fmt(100.0 * row.precision[k]) << "\n";
      s << "EOD\n";
      curves.push_back("$" + name + " using 1:2 with lines lw 2 dt " +
                       kDash[std::min<size_t>(i, 2)] + " lc " + std::to_string(p + 1) + " title " +
                       Quote(reports[p].title + " " + row.score));
    }
    const std::string name = "rel" + std::to_string(p);
    s << "$" << name << " << EOD\n";
    for (const auto& b : c.reliability)
      s << Fmt(b.mean_probability) << " " << Fmt(b.fraction_correct) << "\n";
    s << "EOD\n";
    bins.push_back("$" + name + " using 1:2 with linespoints lw 2 pt 7 lc " +
                   std::to_string(p + 1) + " title " + Quote(reports[p].title));
  }
  RIM_CHECK(!curves.empty()) << "confidence figure: no report has a confidence evaluation";
  auto join = [](const std::vector<std::string>& v) {
    std::string out;
    for (const auto& x : v) out += (out.empty() ? "" : ", ") + x;
    return out;
  };
  s << "set multiplot layout 1,2 title "
    << Quote("Confidence: precision of the accepted poses, and calibration") << " font \",14\"\n"
    << "set grid xtics ytics lc rgb \"#dddddd\"\nset key right top samplen 2.5\n"
    << "set title \"precision vs coverage (most confident first)\"\n"
    << "set xrange [0:100]\nset yrange [0:100]\nset xlabel \"poses accepted (%)\"\n"
    << "set ylabel \"accepted within the target (%)\"\n"
    << "plot " << join(curves) << "\n"
    << "set title \"reliability (10 equal-mass bins)\"\n"
    << "set xrange [0:1]\nset yrange [0:1]\nset xlabel \"mean confidence\"\n"
    << "set ylabel \"fraction within the target\"\nset key left top\n"
    << "plot x with lines dt 3 lc rgb \"#999999\" title \"perfect\", " << join(bins) << "\n"
    << "unset multiplot\n";
  return s.str();
}

FigureFiles WriteReportFigures(const std::vector<EvalReport>& reports, const std::string& dir) {
  RIM_CHECK(!reports.empty()) << "figures: no pipelines";
  FigureFiles out;
  const std::string fig = dir + "/figures";
  fs::create_directories(fig);
  bool latency = false;
  for (const auto& r : reports) latency = latency || !r.latency.empty();
  std::vector<std::pair<std::string, std::string>> jobs;  // name, script
  jobs.emplace_back("recall", RecallFigureScript(reports, dir + "/recall.png"));
  if (latency) jobs.emplace_back("latency", LatencyFigureScript(reports, dir + "/latency.png"));
  jobs.emplace_back("error_cdf", ErrorCdfFigureScript(reports, dir + "/error_cdf.png"));
  bool confidence = false;
  for (const auto& r : reports) confidence = confidence || r.confidence.present();
  if (confidence)
    jobs.emplace_back("confidence", ConfidenceFigureScript(reports, dir + "/confidence.png"));
  for (const auto& [name, script] : jobs) {
    const std::string path = fig + "/" + name + ".gp";
    WriteFileAtomic(path, script);
    out.scripts.push_back(path);
  }
  out.gnuplot = GnuplotAvailable();
  if (!out.gnuplot) {
    spdlog::warn(
        "figures: '{}' (with the pngcairo terminal) is not available, so no PNG was drawn; install "
        "Debian's gnuplot-nox (scripts/setup) or set RIM_GNUPLOT, then run gnuplot on {}/*.gp",
        GnuplotProgram(), fig);
    return out;
  }
  for (size_t i = 0; i < jobs.size(); ++i) {
    RunGnuplot(out.scripts[i]);
    const std::string png = dir + "/" + jobs[i].first + ".png";
    RIM_CHECK(fs::exists(png) && fs::file_size(png) > 0) << "gnuplot wrote no " << png;
    out.pngs.push_back(png);
  }
  return out;
}

}  // namespace rim::eval
