// The figures of `rim eval`, drawn by gnuplot (Debian's gnuplot-nox, pngcairo terminal), one
// figure per question:
//   recall.png     Recall@K (%) per pipeline, retrieval order vs re-ranked order: one panel per
//                  distance (XY, 3D) and radius, clusters R@1 / R@5 / R@10, values on the bars;
//   latency.png    per-query latency per pipeline for each K: the stage medians stacked (input
//                  preparation, encoding, gallery search, matching, USAC-MAGSAC, PnP), with the
//                  paper protocol's mean marked on each bar;
//   error_cdf.png  cumulative pose errors over ALL queries (failures never reach 100 %):
//                  translation (3D solid, XY dashed) and rotation, log error axis;
//   confidence.png precision-coverage of the accepted poses per score and the calibrated
//                  confidence's reliability diagram (runs with a calibration only).
// For each figure the C++ side writes a self-contained gnuplot script (the data inline) under
// <dir>/figures/<name>.gp and runs `gnuplot <script>`; the script can be edited and re-run by hand.
// RIM_GNUPLOT names another gnuplot executable. Without a working gnuplot the PNGs are skipped
// with a warning naming the package (the scripts are still written); a script gnuplot rejects is
// an error with gnuplot's message.
#pragma once

#include <string>
#include <vector>

#include "infer/eval/localization.h"

namespace rim::eval {

// Whether GnuplotProgram() runs and offers the pngcairo terminal.
bool GnuplotAvailable();
// Runs GnuplotProgram() on `script`; throws rim::Error with gnuplot's stderr when it fails.
void RunGnuplot(const std::string& script);

// The scripts of the three figures (exposed for tests); `dir` is where the PNGs go.
std::string RecallFigureScript(const std::vector<EvalReport>& reports, const std::string& png);
std::string LatencyFigureScript(const std::vector<EvalReport>& reports, const std::string& png);
std::string ErrorCdfFigureScript(const std::vector<EvalReport>& reports, const std::string& png);
// confidence.png (when some report has a confidence evaluation): precision of the accepted poses
// against coverage for each score, and the confidence's reliability diagram.
std::string ConfidenceFigureScript(const std::vector<EvalReport>& reports, const std::string& png);

struct FigureFiles {
  std::vector<std::string> pngs;     // written
  std::vector<std::string> scripts;  // written (also when gnuplot is missing)
  bool gnuplot = false;              // gnuplot ran
};
// Writes <dir>/figures/*.gp and, with gnuplot, <dir>/recall.png, latency.png (when some report
// has latency runs) and error_cdf.png.
FigureFiles WriteReportFigures(const std::vector<EvalReport>& reports, const std::string& dir);

}  // namespace rim::eval
