#include "infer/eval/plots.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

#include "data/core/check.h"

namespace rim::eval {
namespace {

const cv::Scalar kPalette[] = {{180, 119, 31}, {14, 127, 255}, {44, 160, 44}, {40, 39, 214},
                               {189, 103, 148}, {75, 86, 140}, {194, 119, 227}, {127, 127, 127}};
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;

cv::Scalar Colour(size_t i) { return kPalette[i % (sizeof(kPalette) / sizeof(kPalette[0]))]; }

double NiceStep(double range, int target) {
  const double raw = range / std::max(1, target);
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 2.5, 5.0, 10.0})
    if (m * p >= raw) return m * p;
  return 10 * p;
}

std::string Format(double v) {
  char buf[32];
  if (std::abs(v) >= 100 || v == std::round(v)) std::snprintf(buf, sizeof(buf), "%.0f", v);
  else if (std::abs(v) >= 1) std::snprintf(buf, sizeof(buf), "%.1f", v);
  else std::snprintf(buf, sizeof(buf), "%.2f", v);
  return buf;
}

void Text(cv::Mat& img, const std::string& s, cv::Point at, double scale, int align_x = 0, int align_y = 0,
          const cv::Scalar& colour = {0, 0, 0}, int thickness = 1) {
  int base = 0;
  const cv::Size sz = cv::getTextSize(s, kFont, scale, thickness, &base);
  at.x -= align_x == 0 ? 0 : (align_x == 1 ? sz.width / 2 : sz.width);
  at.y += align_y == 0 ? 0 : (align_y == 1 ? sz.height / 2 : sz.height);
  cv::putText(img, s, at, kFont, scale, colour, thickness, cv::LINE_AA);
}

struct Frame {
  cv::Mat img;
  cv::Rect plot;
  double x0, x1, y0, y1;
  int X(double x) const { return plot.x + int(std::lround((x - x0) / (x1 - x0) * plot.width)); }
  int Y(double y) const { return plot.y + plot.height - int(std::lround((y - y0) / (y1 - y0) * plot.height)); }
};

Frame MakeFrame(const ChartOptions& o, double x0, double x1, double y0, double y1, bool x_ticks) {
  Frame f;
  f.img = cv::Mat(o.height, o.width, CV_8UC3, cv::Scalar(255, 255, 255));
  f.plot = cv::Rect(90, 60, o.width - 90 - 230, o.height - 60 - 80);
  f.x0 = x0;
  f.x1 = x1 > x0 ? x1 : x0 + 1;
  f.y0 = y0;
  f.y1 = y1 > y0 ? y1 : y0 + 1;
  cv::rectangle(f.img, f.plot, {0, 0, 0}, 1);
  const double ys = NiceStep(f.y1 - f.y0, 6);
  for (double y = std::ceil(f.y0 / ys) * ys; y <= f.y1 + 1e-9; y += ys) {
    const int py = f.Y(y);
    cv::line(f.img, {f.plot.x, py}, {f.plot.x + f.plot.width, py}, {225, 225, 225}, 1);
    cv::line(f.img, {f.plot.x - 5, py}, {f.plot.x, py}, {0, 0, 0}, 1);
    Text(f.img, Format(y), {f.plot.x - 8, py}, 0.5, 2, 1);
  }
  if (x_ticks) {
    const double xs = NiceStep(f.x1 - f.x0, 8);
    for (double x = std::ceil(f.x0 / xs) * xs; x <= f.x1 + 1e-9; x += xs) {
      const int px = f.X(x);
      cv::line(f.img, {px, f.plot.y + f.plot.height}, {px, f.plot.y + f.plot.height + 5}, {0, 0, 0}, 1);
      Text(f.img, Format(x), {px, f.plot.y + f.plot.height + 10}, 0.5, 1, 2);
    }
  }
  Text(f.img, o.title, {f.plot.x + f.plot.width / 2, 35}, 0.75, 1, 0, {0, 0, 0}, 2);
  Text(f.img, o.x_label, {f.plot.x + f.plot.width / 2, o.height - 25}, 0.6, 1, 0);
  // Vertical y label: draw horizontally into a buffer and rotate.
  int base = 0;
  const cv::Size sz = cv::getTextSize(o.y_label, kFont, 0.6, 1, &base);
  cv::Mat label(sz.height + base + 4, sz.width + 4, CV_8UC3, cv::Scalar(255, 255, 255));
  cv::putText(label, o.y_label, {2, sz.height + 1}, kFont, 0.6, {0, 0, 0}, 1, cv::LINE_AA);
  cv::Mat rotated;
  cv::rotate(label, rotated, cv::ROTATE_90_COUNTERCLOCKWISE);
  const int ly = std::max(0, f.plot.y + f.plot.height / 2 - rotated.rows / 2);
  if (ly + rotated.rows <= f.img.rows && rotated.cols + 10 <= f.img.cols)
    rotated.copyTo(f.img(cv::Rect(10, ly, rotated.cols, rotated.rows)));
  return f;
}

void Legend(Frame& f, const std::vector<Series>& series) {
  const int x = f.plot.x + f.plot.width + 15;
  int y = f.plot.y + 10;
  for (size_t i = 0; i < series.size(); ++i) {
    cv::rectangle(f.img, cv::Rect(x, y, 18, 12), Colour(i), cv::FILLED);
    Text(f.img, series[i].label, {x + 26, y + 6}, 0.5, 0, 1);
    y += 24;
  }
}

void Save(const std::string& path, const cv::Mat& img) {
  RIM_CHECK(cv::imwrite(path, img)) << "cannot write plot " << path;
}

}  // namespace

void DrawBarChart(const std::string& path, const std::vector<std::string>& categories,
                  const std::vector<Series>& series, const ChartOptions& o) {
  RIM_CHECK(!categories.empty() && !series.empty()) << "bar chart " << path << ": nothing to draw";
  double hi = o.y_max;
  if (hi <= o.y_min) {
    hi = o.y_min;
    for (const auto& s : series)
      for (double v : s.y)
        if (std::isfinite(v)) hi = std::max(hi, v);
    hi = hi > o.y_min ? hi * 1.1 : o.y_min + 1;
  }
  Frame f = MakeFrame(o, 0, double(categories.size()), o.y_min, hi, false);
  const double group = 1.0, bar = 0.8 / series.size();
  for (size_t c = 0; c < categories.size(); ++c) {
    const int cx = f.X(c * group + 0.5);
    Text(f.img, categories[c], {cx, f.plot.y + f.plot.height + 10}, 0.4, 1, 2);
    for (size_t s = 0; s < series.size(); ++s) {
      RIM_CHECK(series[s].y.size() == categories.size())
          << "bar chart " << path << ": series '" << series[s].label << "' has " << series[s].y.size()
          << " values for " << categories.size() << " categories";
      const double v = series[s].y[c];
      if (!std::isfinite(v)) continue;
      const double left = c * group + 0.1 + s * bar;
      cv::rectangle(f.img, cv::Point(f.X(left), f.Y(std::min(v, hi))), cv::Point(f.X(left + bar) - 1, f.Y(o.y_min)),
                    Colour(s), cv::FILLED);
      Text(f.img, Format(v), {f.X(left + bar / 2), f.Y(std::min(v, hi)) - 4}, 0.35, 1, 0);
    }
  }
  Legend(f, series);
  Save(path, f.img);
}

void DrawLineChart(const std::string& path, const std::vector<Series>& series, const ChartOptions& o) {
  RIM_CHECK(!series.empty()) << "line chart " << path << ": nothing to draw";
  double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, hi = o.y_max;
  double data_hi = o.y_min;
  for (const auto& s : series) {
    RIM_CHECK(s.x.size() == s.y.size()) << "line chart " << path << ": series '" << s.label << "' x/y sizes differ";
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
      if (o.x_max > 0 && s.x[i] > o.x_max) continue;
      x0 = std::min(x0, s.x[i]);
      x1 = std::max(x1, s.x[i]);
      data_hi = std::max(data_hi, s.y[i]);
    }
  }
  if (!std::isfinite(x0)) x0 = 0, x1 = 1;
  if (o.step) x0 = std::min(x0, 0.0);
  if (o.x_max > 0) x1 = o.x_max;
  if (hi <= o.y_min) hi = data_hi > o.y_min ? data_hi * 1.1 : o.y_min + 1;
  Frame f = MakeFrame(o, x0, x1 > x0 ? x1 : x0 + 1, o.y_min, hi, true);
  cv::Mat& img = f.img;
  for (size_t s = 0; s < series.size(); ++s) {
    std::vector<cv::Point> pts;
    double prev_y = o.y_min;
    for (size_t i = 0; i < series[s].x.size(); ++i) {
      const double x = series[s].x[i], y = series[s].y[i];
      if (!std::isfinite(x) || !std::isfinite(y)) continue;
      if (o.x_max > 0 && x > o.x_max) break;
      if (o.step) pts.emplace_back(f.X(x), f.Y(prev_y));
      pts.emplace_back(f.X(x), f.Y(y));
      prev_y = y;
    }
    if (pts.empty()) continue;
    if (o.step) pts.emplace_back(f.X(f.x1), f.Y(prev_y));
    cv::polylines(img, pts, false, Colour(s), 2, cv::LINE_AA);
    if (!o.step)
      for (const auto& p : pts) cv::circle(img, p, 4, Colour(s), cv::FILLED, cv::LINE_AA);
  }
  Legend(f, series);
  Save(path, img);
}

}  // namespace rim::eval
