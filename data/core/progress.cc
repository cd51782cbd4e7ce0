#include "data/core/progress.h"

#include <unistd.h>

#include <cmath>
#include <cstdio>

namespace rim {

std::string FormatDuration(double s) {
  char buf[32];
  if (!std::isfinite(s) || s < 0) return "?";
  if (s < 60) {
    std::snprintf(buf, sizeof(buf), "%.1fs", s);
  } else if (s < 3600) {
    std::snprintf(buf, sizeof(buf), "%dm%02ds", int(s / 60), int(s) % 60);
  } else {
    std::snprintf(buf, sizeof(buf), "%dh%02dm", int(s / 3600), (int(s) % 3600) / 60);
  }
  return buf;
}

ProgressBar::ProgressBar(std::string label, int64_t total, bool enabled)
    : label_(std::move(label)),
      total_(total),
      enabled_(enabled),
      tty_(isatty(fileno(stderr))),
      start_(std::chrono::steady_clock::now()),
      last_draw_(start_) {}

ProgressBar::~ProgressBar() {
  if (!finished_) Finish();
}

double ProgressBar::ElapsedSeconds() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

void ProgressBar::Update(int64_t n, const std::string& postfix) {
  count_ += n;
  if (!postfix.empty()) postfix_ = postfix;
  if (!enabled_) return;
  auto now = std::chrono::steady_clock::now();
  if (tty_) {
    if (std::chrono::duration<double>(now - last_draw_).count() < 0.1 && count_ != total_) return;
    last_draw_ = now;
    Draw(false);
  } else if (total_ > 0) {
    int decile = int(10 * count_ / total_);
    if (decile != last_decile_) {
      last_decile_ = decile;
      Draw(false);
    }
  }
}

void ProgressBar::Finish() {
  if (finished_) return;
  finished_ = true;
  if (enabled_) Draw(true);
}

void ProgressBar::Draw(bool final_draw) {
  double elapsed = ElapsedSeconds();
  double rate = elapsed > 0 ? count_ / elapsed : 0.0;
  std::string line = label_ + " ";
  char buf[160];
  if (total_ > 0) {
    double frac = std::min(1.0, double(count_) / double(total_));
    const int width = 24;
    int filled = int(frac * width);
    line += "[" + std::string(filled, '#') + std::string(width - filled, '.') + "] ";
    double eta = rate > 0 ? (total_ - count_) / rate : NAN;
    std::snprintf(buf, sizeof(buf), "%lld/%lld %3.0f%% %.2f it/s %s %s", (long long)count_,
                  (long long)total_, 100 * frac, rate, FormatDuration(elapsed).c_str(),
                  final_draw ? "" : ("ETA " + FormatDuration(eta)).c_str());
  } else {
    std::snprintf(buf, sizeof(buf), "%lld %.2f it/s %s", (long long)count_, rate,
                  FormatDuration(elapsed).c_str());
  }
  line += buf;
  if (!postfix_.empty()) line += " " + postfix_;
  if (tty_) {
    std::fprintf(stderr, "\r\033[K%s%s", line.c_str(), final_draw ? "\n" : "");
  } else {
    std::fprintf(stderr, "%s\n", line.c_str());
  }
  std::fflush(stderr);
}

}  // namespace rim
