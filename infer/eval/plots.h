// Minimal chart drawing with OpenCV (no Python plotting on the target machines): grouped bar
// charts and line charts with axes, ticks, axis labels, a title and a legend, written as PNG.
#pragma once

#include <string>
#include <vector>

namespace rim::eval {

struct Series {
  std::string label;
  std::vector<double> x;  // line charts; ignored by bar charts
  std::vector<double> y;
};

struct ChartOptions {
  std::string title;
  std::string x_label;
  std::string y_label;
  int width = 960, height = 600;
  double y_min = 0;
  double y_max = -1;  // <= y_min: from the data
  double x_max = -1;  // line charts: > 0 clips the x axis there (points beyond are dropped)
  bool step = false;  // line charts: draw as a step function (CDFs)
};

// Bars: one group per category, one bar per series (series[s].y[c]).
void DrawBarChart(const std::string& path, const std::vector<std::string>& categories,
                  const std::vector<Series>& series, const ChartOptions& options);
// Lines with markers.
void DrawLineChart(const std::string& path, const std::vector<Series>& series, const ChartOptions& options);

}  // namespace rim::eval
