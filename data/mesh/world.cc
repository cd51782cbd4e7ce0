#include "data/mesh/world.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

#include "data/core/check.h"
#include "data/core/random.h"

namespace rim {
namespace {

// ---- deterministic randomness (no std:: distributions: identical on every platform) ----
uint64_t Mix(uint64_t z) { return SplitMix64(z); }
uint64_t Hash(uint64_t a, uint64_t b, uint64_t c = 0, uint64_t d = 0) {
  return Mix(Mix(Mix(Mix(a) ^ b) ^ c) ^ d);
}
double Hash01(uint64_t a, uint64_t b, uint64_t c = 0, uint64_t d = 0) {
  return (Hash(a, b, c, d) >> 11) * (1.0 / 9007199254740992.0);
}

class Rng {
 public:
  explicit Rng(uint64_t seed) : state_(Mix(seed)) {}
  double Uniform() { return (Next() >> 11) * (1.0 / 9007199254740992.0); }
  double Uniform(double a, double b) { return a + (b - a) * Uniform(); }
  int Int(int lo, int hi) {
    return lo + static_cast<int>(Uniform() * (hi - lo + 1)) % (hi - lo + 1);
  }
  bool Chance(double p) { return Uniform() < p; }

 private:
  uint64_t Next() { return Mix(state_ += 0x9E3779B97F4A7C15ull); }
  uint64_t state_;
};

// Value noise in [0, 1] with smoothstep interpolation, and its fractal sum.
double ValueNoise(double x, double y, uint64_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const int64_t ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
  double tx = x - fx, ty = y - fy;
  tx = tx * tx * (3 - 2 * tx);
  ty = ty * ty * (3 - 2 * ty);
  const double a = Hash01(seed, ix, iy), b = Hash01(seed, ix + 1, iy);
  const double c = Hash01(seed, ix, iy + 1), d = Hash01(seed, ix + 1, iy + 1);
  return (a + tx * (b - a)) + ty * ((c + tx * (d - c)) - (a + tx * (b - a)));
}
double Fbm(double x, double y, uint64_t seed, int octaves) {
  double sum = 0, amp = 1, norm = 0;
  for (int o = 0; o < octaves; ++o) {
    sum += amp * ValueNoise(x, y, seed + 7919 * o);
    norm += amp;
    amp *= 0.5;
    x *= 2.03;
    y *= 2.03;
  }
  return sum / norm;
}

using Color = Eigen::Vector3f;
Color Rgb(int r, int g, int b) { return Color(r, g, b) / 255.0f; }
Color Mixc(const Color& a, const Color& b, double t) { return a + static_cast<float>(t) * (b - a); }

enum class Use { kBuildings, kParking, kPark, kPlaza, kField, kPond };

struct Block {
  double x0, y0, x1, y1;
  Use use;
  uint64_t id;
  double angle;  // field stripes / paths orientation
  Color tone;    // per-block base colour variation
};

struct Building {
  double x0, y0, x1, y1, base, height;
  int facade, roof;
  Color tint;
  double roof_u, roof_v;  // random roof texture offset
  bool tiered;
};

struct Tree {
  double x, y, base, radius, height;
  Color tint;
};

struct Car {
  double x, y, angle, len, wid;
  Color color;
};

struct Layout {
  std::vector<double> xroads, xwidth, yroads, ywidth;  // road centre lines (x = const, y = const)
  std::vector<Block> blocks;
  std::vector<Building> buildings;
  std::vector<Tree> trees;
  std::vector<Car> cars;
  bool river = false;
  double river_amp = 0, river_len = 1, river_phase = 0, river_off = 0, river_width = 0;
};

double TerrainHeight(const WorldOptions& o, double x, double y) {
  const double n = Fbm(x / 260.0 + 17.3, y / 260.0 - 4.1, o.seed * 31 + 5, 4);
  return o.relief_m * 2.0 * (n - 0.5);
}

double RiverDistance(const Layout& l, double x, double y) {
  const double cy = l.river_off + l.river_amp * std::sin(x / l.river_len + l.river_phase);
  return std::abs(y - cy);
}

void Roads(Rng& rng, double half, double min_gap, double max_gap, std::vector<double>* c,
           std::vector<double>* w) {
  double p = -half + rng.Uniform(0.3, 0.8) * min_gap;
  while (p < half - 0.3 * min_gap) {
    c->push_back(p);
    w->push_back(rng.Uniform(7.0, 14.0));
    p += rng.Uniform(min_gap, max_gap);
  }
}

Layout MakeLayout(const WorldOptions& o) {
  Rng rng(Hash(o.seed, 0x1a40u));
  Layout l;
  const double half = o.size_m / 2;
  const bool urban = o.style == "urban", park = o.style == "park";
  const double gmin = urban ? 60 : park ? 110 : 75, gmax = urban ? 115 : park ? 210 : 150;
  Roads(rng, half, gmin, gmax, &l.xroads, &l.xwidth);
  Roads(rng, half, gmin, gmax, &l.yroads, &l.ywidth);
  l.river = !urban;
  l.river_amp = rng.Uniform(15, 45);
  l.river_len = rng.Uniform(50, 110);
  l.river_phase = rng.Uniform(0, 6.283);
  l.river_off = rng.Uniform(-0.3, 0.3) * half;
  l.river_width = rng.Uniform(16, 30);

  // Blocks between consecutive roads (and the area edges).
  std::vector<double> xs{-half}, ys{-half};
  for (size_t i = 0; i < l.xroads.size(); ++i) xs.push_back(l.xroads[i]);
  for (size_t i = 0; i < l.yroads.size(); ++i) ys.push_back(l.yroads[i]);
  xs.push_back(half);
  ys.push_back(half);
  auto hw = [](const std::vector<double>& w, size_t i) { return i < w.size() ? w[i] / 2 : 0.0; };
  for (size_t i = 0; i + 1 < xs.size(); ++i) {
    for (size_t j = 0; j + 1 < ys.size(); ++j) {
      Block b;
      b.x0 = xs[i] + (i > 0 ? hw(l.xwidth, i - 1) : 0);
      b.x1 = xs[i + 1] - (i + 1 < xs.size() - 1 ? hw(l.xwidth, i) : 0);
      b.y0 = ys[j] + (j > 0 ? hw(l.ywidth, j - 1) : 0);
      b.y1 = ys[j + 1] - (j + 1 < ys.size() - 1 ? hw(l.ywidth, j) : 0);
      b.id = l.blocks.size();
      const double r = rng.Uniform();
      std::array<double, 6> p;  // buildings, parking, park, plaza, field, pond
      if (urban)
        p = {0.72, 0.08, 0.1, 0.08, 0.0, 0.02};
      else if (park)
        p = {0.12, 0.05, 0.38, 0.07, 0.3, 0.08};
      else
        p = {0.42, 0.1, 0.18, 0.05, 0.2, 0.05};
      double acc = 0;
      int k = 0;
      for (; k < 5; ++k) {
        acc += p[k];
        if (r < acc) break;
      }
      b.use = static_cast<Use>(k);
      b.angle = rng.Uniform(0, M_PI);
      b.tone = Color(rng.Uniform(-1, 1), rng.Uniform(-1, 1), rng.Uniform(-1, 1));
      l.blocks.push_back(b);
    }
  }

  // Buildings: recursive lot splitting inside building blocks (with a sidewalk inset).
  for (const Block& b : l.blocks) {
    if (b.use != Use::kBuildings) continue;
    std::vector<std::array<double, 4>> lots{{b.x0 + 3, b.y0 + 3, b.x1 - 3, b.y1 - 3}}, done;
    while (!lots.empty()) {
      auto lot = lots.back();
      lots.pop_back();
      const double w = lot[2] - lot[0], h = lot[3] - lot[1];
      const double limit = rng.Uniform(18, 42);
      if (std::max(w, h) > limit) {
        const double t = rng.Uniform(0.35, 0.65);
        if (w > h) {
          const double m = lot[0] + t * w;
          lots.push_back({lot[0], lot[1], m, lot[3]});
          lots.push_back({m, lot[1], lot[2], lot[3]});
        } else {
          const double m = lot[1] + t * h;
          lots.push_back({lot[0], lot[1], lot[2], m});
          lots.push_back({lot[0], m, lot[2], lot[3]});
        }
      } else {
        done.push_back(lot);
      }
    }
    for (const auto& lot : done) {
      if (!rng.Chance(0.86)) continue;
      Building bd;
      const double inset = rng.Uniform(1.0, 4.0);
      bd.x0 = lot[0] + inset;
      bd.y0 = lot[1] + inset;
      bd.x1 = lot[2] - inset;
      bd.y1 = lot[3] - inset;
      if (bd.x1 - bd.x0 < 5 || bd.y1 - bd.y0 < 5) continue;
      const double tall = urban ? 1.0 : 0.45;
      bd.height = 6 + tall * std::pow(rng.Uniform(), 2.2) * 55 + rng.Uniform(0, 6);
      double lo = 1e9;
      for (double x : {bd.x0, bd.x1})
        for (double y : {bd.y0, bd.y1}) lo = std::min(lo, TerrainHeight(o, x, y));
      bd.base = lo - 0.5;
      bd.facade = rng.Int(0, 5);
      bd.roof = rng.Int(0, 3);
      bd.tint = Color(rng.Uniform(0.8, 1.15), rng.Uniform(0.8, 1.15), rng.Uniform(0.8, 1.15));
      bd.roof_u = rng.Uniform();
      bd.roof_v = rng.Uniform();
      bd.tiered = bd.height > 20 && rng.Chance(0.4);
      l.buildings.push_back(bd);
    }
  }

  // Trees: dense in parks, sparse along roads and beside fields.
  for (const Block& b : l.blocks) {
    const double area = std::max(0.0, (b.x1 - b.x0) * (b.y1 - b.y0));
    int n = 0;
    if (b.use == Use::kPark) n = static_cast<int>(area / rng.Uniform(90, 220));
    if (b.use == Use::kField) n = static_cast<int>(area / 3000);
    if (b.use == Use::kBuildings || b.use == Use::kPlaza) n = static_cast<int>(area / 1800);
    for (int t = 0; t < n; ++t) {
      Tree tr;
      if (b.use == Use::kPark) {
        // Clumps: sample around a few clump centres.
        tr.x = rng.Uniform(b.x0 + 2, b.x1 - 2);
        tr.y = rng.Uniform(b.y0 + 2, b.y1 - 2);
      } else {
        // Along the block edge.
        const bool along_x = rng.Chance(0.5);
        tr.x =
            along_x ? rng.Uniform(b.x0 + 1, b.x1 - 1) : (rng.Chance(0.5) ? b.x0 + 1.5 : b.x1 - 1.5);
        tr.y =
            along_x ? (rng.Chance(0.5) ? b.y0 + 1.5 : b.y1 - 1.5) : rng.Uniform(b.y0 + 1, b.y1 - 1);
      }
      if (l.river && RiverDistance(l, tr.x, tr.y) < l.river_width / 2 + 2) continue;
      tr.radius = rng.Uniform(2.0, 5.5);
      tr.height = rng.Uniform(6, 16);
      tr.base = TerrainHeight(o, tr.x, tr.y);
      tr.tint = Color(rng.Uniform(0.75, 1.2), rng.Uniform(0.8, 1.2), rng.Uniform(0.7, 1.1));
      l.trees.push_back(tr);
    }
  }
  return l;
}

// Cars depend on the appearance variant (they move between the mesh capture and a flight).
void PlaceCars(const WorldOptions& o, Layout* l) {
  Rng rng(Hash(o.seed, 0xca75u, o.variant));
  const double half = o.size_m / 2;
  const std::array<Color, 7> paint{Rgb(230, 230, 230), Rgb(20, 20, 25),    Rgb(160, 20, 25),
                                   Rgb(30, 60, 140),   Rgb(140, 140, 145), Rgb(200, 180, 40),
                                   Rgb(40, 110, 60)};
  auto add_lane_cars = [&](double c, double w, bool vertical) {
    const int n = static_cast<int>(o.size_m / rng.Uniform(12, 40));
    for (int i = 0; i < n; ++i) {
      Car car;
      const double along = rng.Uniform(-half, half);
      const double lane = (rng.Chance(0.5) ? 1 : -1) * w / 4;
      car.x = vertical ? c + lane : along;
      car.y = vertical ? along : c + lane;
      car.angle = vertical ? M_PI / 2 : 0;
      car.len = rng.Uniform(3.8, 5.2);
      car.wid = rng.Uniform(1.7, 2.0);
      car.color = paint[rng.Int(0, 6)];
      l->cars.push_back(car);
    }
  };
  for (size_t i = 0; i < l->xroads.size(); ++i) add_lane_cars(l->xroads[i], l->xwidth[i], true);
  for (size_t i = 0; i < l->yroads.size(); ++i) add_lane_cars(l->yroads[i], l->ywidth[i], false);
  for (const Block& b : l->blocks) {
    if (b.use != Use::kParking) continue;
    for (double y = b.y0 + 4; y + 5 < b.y1 - 2; y += 6.0) {
      for (double x = b.x0 + 3; x + 2.5 < b.x1 - 2; x += 2.6) {
        if (!rng.Chance(0.55)) continue;
        Car car;
        car.x = x + 1.3;
        car.y = y + 2.5;
        car.angle = M_PI / 2;
        car.len = rng.Uniform(4, 5);
        car.wid = 1.8;
        car.color = paint[rng.Int(0, 6)];
        l->cars.push_back(car);
      }
    }
  }
}

// Ground colour at (x, y): roads, blocks by land use, water. `season` in [0, 1] shifts colours.
Color GroundColor(const WorldOptions& o, const Layout& l, double x, double y, double season) {
  const uint64_t s = o.seed * 977;
  const double fine = Fbm(x / 0.9, y / 0.9, s + 1, 2);
  const double mid = Fbm(x / 6.0, y / 6.0, s + 2, 3);
  const double coarse = Fbm(x / 40.0, y / 40.0, s + 3, 3);
  // Water.
  if (l.river && RiverDistance(l, x, y) < l.river_width / 2) {
    const double d = RiverDistance(l, x, y) / (l.river_width / 2);
    const Color deep = Mixc(Rgb(30, 70, 95), Rgb(50, 80, 70), season), shore = Rgb(70, 105, 110);
    Color c = Mixc(deep, shore, d * d);
    return c * static_cast<float>(0.85 + 0.25 * Fbm(x / 3.0 + y / 7.0, y / 1.5, s + 4, 3));
  }
  if (l.river && RiverDistance(l, x, y) < l.river_width / 2 + 2.5) {
    return Rgb(150, 140, 115) * static_cast<float>(0.8 + 0.3 * fine);  // banks
  }
  // Roads (x = const and y = const).
  for (int pass = 0; pass < 2; ++pass) {
    const auto& cs = pass == 0 ? l.xroads : l.yroads;
    const auto& ws = pass == 0 ? l.xwidth : l.ywidth;
    const double across = pass == 0 ? x : y, along = pass == 0 ? y : x;
    for (size_t i = 0; i < cs.size(); ++i) {
      const double d = across - cs[i];
      if (std::abs(d) < ws[i] / 2) {
        Color c = Rgb(72, 72, 76) * static_cast<float>(0.8 + 0.25 * mid + 0.15 * fine);
        const bool dashed = std::fmod(std::abs(along) + 50 * i, 9.0) < 4.5;
        if (std::abs(d) < 0.12 && dashed) c = Rgb(225, 215, 160);
        if (std::abs(std::abs(d) - (ws[i] / 2 - 0.6)) < 0.1) c = Rgb(210, 210, 210);
        // Crosswalks near intersections with the other road family.
        const auto& other = pass == 0 ? l.yroads : l.xroads;
        const auto& ow = pass == 0 ? l.ywidth : l.xwidth;
        for (size_t j = 0; j < other.size(); ++j) {
          const double e = std::abs(along - other[j]) - ow[j] / 2;
          if (e > 0.5 && e < 3.5 && std::fmod(across + 100, 1.2) < 0.6) c = Rgb(220, 220, 220);
          if (e < 0) c = Rgb(78, 78, 82) * static_cast<float>(0.8 + 0.25 * mid + 0.15 * fine);
        }
        return c;
      }
    }
  }
  // Block lookup.
  const Block* blk = nullptr;
  for (const Block& b : l.blocks) {
    if (x >= b.x0 && x < b.x1 && y >= b.y0 && y < b.y1) {
      blk = &b;
      break;
    }
  }
  if (!blk) return Rgb(160, 160, 150) * static_cast<float>(0.85 + 0.2 * fine);  // kerbs
  const Block& b = *blk;
  const Color tone = b.tone * 0.06f;
  const double bx = x - b.x0, by = y - b.y0;
  const double ca = std::cos(b.angle), sa = std::sin(b.angle);
  const double u = x * ca + y * sa, v = -x * sa + y * ca;
  const Color grass = Mixc(Rgb(70, 115, 50), Rgb(150, 140, 70), season);
  switch (b.use) {
    case Use::kBuildings: {
      // Sidewalk band then courtyard paving / gardens.
      const double edge = std::min({bx, by, b.x1 - x, b.y1 - y});
      if (edge < 3)
        return (Rgb(175, 170, 160) + tone) * static_cast<float>(0.85 + 0.15 * fine + 0.1 * mid);
      const double g = Fbm(x / 12.0, y / 12.0, s + 9 + b.id, 3);
      if (g > 0.62) return (grass + tone) * static_cast<float>(0.75 + 0.35 * mid);
      return (Rgb(140, 132, 120) + tone) * static_cast<float>(0.8 + 0.2 * fine + 0.15 * coarse);
    }
    case Use::kParking: {
      Color c = (Rgb(95, 95, 98) + tone) * static_cast<float>(0.85 + 0.2 * mid + 0.1 * fine);
      const double ry = std::fmod(by - 4 + 600, 6.0), rx = std::fmod(bx - 3 + 600, 2.6);
      if (ry < 5 && rx < 0.12) c = Rgb(215, 215, 210);
      return c;
    }
    case Use::kPark: {
      Color c = (grass + tone) * static_cast<float>(0.7 + 0.3 * mid + 0.15 * coarse + 0.1 * fine);
      // Winding gravel paths.
      const double path = std::sin(u / 17.0 + 3 * Fbm(u / 40, v / 40, s + 11 + b.id, 2)) * 12 -
                          std::fmod(v + 1e4, 40.0) + 20;
      if (std::abs(path) < 1.2) c = Rgb(185, 170, 135) * static_cast<float>(0.85 + 0.2 * fine);
      // Flower beds.
      if (Fbm(x / 5.0, y / 5.0, s + 12 + b.id, 2) > 0.78)
        c = Mixc(Rgb(190, 60, 80), Rgb(200, 150, 60), season);
      return c;
    }
    case Use::kPlaza: {
      const int64_t tx = static_cast<int64_t>(std::floor(x / 1.5)),
                    ty = static_cast<int64_t>(std::floor(y / 1.5));
      const double t = Hash01(s + 13, tx, ty);
      Color c = (Rgb(180, 160, 140) + tone) * static_cast<float>(0.8 + 0.25 * t + 0.1 * fine);
      if (std::fmod(x + 1e4, 1.5) < 0.08 || std::fmod(y + 1e4, 1.5) < 0.08) c *= 0.7f;
      return c;
    }
    case Use::kField: {
      // Crop stripes; each field has its own pair of colours, harvested in the other season.
      const double h = Hash01(s + 14, b.id);
      const std::array<Color, 4> summer{Rgb(120, 150, 55), Rgb(175, 160, 70), Rgb(90, 130, 60),
                                        Rgb(150, 120, 80)};
      const std::array<Color, 4> autumn{Rgb(150, 115, 70), Rgb(200, 175, 110), Rgb(110, 95, 60),
                                        Rgb(125, 90, 60)};
      const int k = static_cast<int>(h * 4) % 4;
      const Color base = Mixc(summer[k], autumn[k], season);
      const double stripe = 0.5 + 0.5 * std::sin(u * 2 * M_PI / (1.5 + 2.5 * h));
      return (base + tone) * static_cast<float>(0.78 + 0.18 * stripe + 0.12 * coarse + 0.08 * fine);
    }
    case Use::kPond: {
      const double cx = (b.x0 + b.x1) / 2, cy = (b.y0 + b.y1) / 2;
      const double ex = (x - cx) / (0.4 * (b.x1 - b.x0)), ey = (y - cy) / (0.35 * (b.y1 - b.y0));
      const double r =
          std::sqrt(ex * ex + ey * ey) + 0.15 * (Fbm(x / 15, y / 15, s + 15 + b.id, 2) - 0.5);
      if (r < 1)
        return Rgb(40, 80, 100) * static_cast<float>(0.85 + 0.2 * Fbm(x / 2.0, y, s + 16, 2));
      return (grass + tone) * static_cast<float>(0.7 + 0.3 * mid + 0.1 * fine);
    }
  }
  return grass;
}

Texture MakeGroundTexture(const WorldOptions& o, const Layout& l, double season) {
  Texture t;
  const int n = std::max(16, static_cast<int>(std::lround(o.size_m / o.texel_m)));
  t.width = t.height = n;
  t.rgb.resize(static_cast<size_t>(n) * n * 3);
  const double half = o.size_m / 2, step = o.size_m / n;
  for (int r = 0; r < n; ++r) {
    const double y = half - (r + 0.5) * step;
    for (int c = 0; c < n; ++c) {
      const double x = -half + (c + 0.5) * step;
      const Color col = GroundColor(o, l, x, y, season);
      uint8_t* p = &t.rgb[(static_cast<size_t>(r) * n + c) * 3];
      for (int k = 0; k < 3; ++k)
        p[k] = static_cast<uint8_t>(std::clamp(col[k] * 255.0f, 0.0f, 255.0f));
    }
  }
  // Stamps: car bodies (with a darker windscreen) and tree shadows.
  auto stamp = [&](double cx, double cy, double hl, double hw, double ang, auto&& shade) {
    const double ca = std::cos(ang), sa = std::sin(ang), rad = std::hypot(hl, hw);
    const int c0 = std::max(0, static_cast<int>((cx - rad + half) / step)),
              c1 = std::min(n - 1, static_cast<int>((cx + rad + half) / step));
    const int r0 = std::max(0, static_cast<int>((half - cy - rad) / step)),
              r1 = std::min(n - 1, static_cast<int>((half - cy + rad) / step));
    for (int r = r0; r <= r1; ++r) {
      for (int c = c0; c <= c1; ++c) {
        const double x = -half + (c + 0.5) * step - cx, y = half - (r + 0.5) * step - cy;
        const double a = x * ca + y * sa, b = -x * sa + y * ca;
        if (std::abs(a) <= hl && std::abs(b) <= hw)
          shade(&t.rgb[(static_cast<size_t>(r) * n + c) * 3], a / hl, b / hw);
      }
    }
  };
  for (const Car& car : l.cars) {
    stamp(car.x, car.y, car.len / 2, car.wid / 2, car.angle, [&](uint8_t* p, double a, double b) {
      Color col = car.color;
      if (a > 0.25 && a < 0.5) col *= 0.35f;  // windscreen
      if (std::abs(b) > 0.85) col *= 0.7f;    // sides
      for (int k = 0; k < 3; ++k)
        p[k] = static_cast<uint8_t>(std::clamp(col[k] * 255.0f, 0.0f, 255.0f));
    });
  }
  for (const Tree& tr : l.trees) {
    // Shadow to the north-east (sun from the south-west), an ellipse.
    const double sx = tr.x + 0.35 * tr.height, sy = tr.y + 0.35 * tr.height;
    stamp(sx, sy, tr.radius * 1.1, tr.radius * 0.9, M_PI / 4, [&](uint8_t* p, double a, double b) {
      if (a * a + b * b <= 1)
        for (int k = 0; k < 3; ++k) p[k] = static_cast<uint8_t>(p[k] * 0.6);
    });
  }
  return t;
}

// Facade tile: 4 windows x 4 floors, one of six styles.
Texture MakeFacadeTexture(int style, uint64_t seed) {
  Texture t;
  t.width = t.height = 128;
  t.rgb.resize(128 * 128 * 3);
  const std::array<Color, 6> wall{Rgb(200, 190, 170), Rgb(150, 90, 70),   Rgb(185, 185, 190),
                                  Rgb(110, 115, 125), Rgb(220, 210, 190), Rgb(160, 150, 120)};
  const std::array<Color, 6> glass{Rgb(60, 80, 100), Rgb(40, 45, 55), Rgb(90, 120, 140),
                                   Rgb(30, 60, 80),  Rgb(70, 70, 70), Rgb(50, 70, 60)};
  const double wfrac = 0.22 + 0.06 * (style % 3), hfrac = 0.45 + 0.08 * (style % 4);
  for (int r = 0; r < 128; ++r) {
    for (int c = 0; c < 128; ++c) {
      const double fu = std::fmod(c / 32.0, 1.0), fv = std::fmod(r / 32.0, 1.0);
      const bool window = std::abs(fu - 0.5) < wfrac && std::abs(fv - 0.5) < hfrac / 2 + 0.1;
      const double n = 0.85 + 0.2 * Fbm(c / 6.0, r / 6.0, seed + style, 2);
      const int wi = c / 32, fi = r / 32;
      const double lit = Hash01(seed + 3, style, wi, fi);
      Color col = window ? glass[style] * static_cast<float>(0.7 + 0.6 * lit)
                         : wall[style] * static_cast<float>(n);
      if (!window && std::abs(fv - 0.05) < 0.04) col *= 0.75f;  // floor band
      uint8_t* p = &t.rgb[(static_cast<size_t>(r) * 128 + c) * 3];
      for (int k = 0; k < 3; ++k)
        p[k] = static_cast<uint8_t>(std::clamp(col[k] * 255.0f, 0.0f, 255.0f));
    }
  }
  return t;
}

// Roof texture covering 64 m (repeat), one of four styles: gravel with HVAC boxes, tiles, membrane
// with skylights, green roof.
Texture MakeRoofTexture(int style, uint64_t seed) {
  Texture t;
  const int n = 256;  // 0.25 m per texel
  t.width = t.height = n;
  t.rgb.resize(static_cast<size_t>(n) * n * 3);
  const std::array<Color, 4> base{Rgb(135, 135, 130), Rgb(160, 80, 55), Rgb(60, 60, 65),
                                  Rgb(90, 120, 65)};
  for (int r = 0; r < n; ++r) {
    for (int c = 0; c < n; ++c) {
      const double fine = Fbm(c / 1.5, r / 1.5, seed + 20 + style, 2),
                   mid = Fbm(c / 12.0, r / 12.0, seed + 21 + style, 3);
      Color col = base[style] * static_cast<float>(0.75 + 0.25 * mid + 0.15 * fine);
      if (style == 1 && (r % 4 == 0)) col *= 0.7f;                                // tile rows
      if (style == 2 && (r % 40 < 6) && (c % 48 < 10)) col = Rgb(170, 190, 200);  // skylights
      const int bx = c / 24, by = r / 24;
      if (style == 0 && Hash01(seed + 22, bx, by) > 0.8 && (c % 24) > 4 && (c % 24) < 16 &&
          (r % 24) > 6 && (r % 24) < 20)
        col = Rgb(200, 200, 205) * static_cast<float>(0.8 + 0.2 * fine);  // HVAC units
      uint8_t* p = &t.rgb[(static_cast<size_t>(r) * n + c) * 3];
      for (int k = 0; k < 3; ++k)
        p[k] = static_cast<uint8_t>(std::clamp(col[k] * 255.0f, 0.0f, 255.0f));
    }
  }
  return t;
}

Texture MakeFoliageTexture(double season, uint64_t seed) {
  Texture t;
  t.width = t.height = 64;
  t.rgb.resize(64 * 64 * 3);
  const Color leaf = Mixc(Rgb(55, 100, 40), Rgb(165, 100, 40), season);
  for (int r = 0; r < 64; ++r) {
    for (int c = 0; c < 64; ++c) {
      const double n = Fbm(c / 3.0, r / 3.0, seed + 30, 3);
      const Color col = leaf * static_cast<float>(0.55 + 0.7 * n);
      uint8_t* p = &t.rgb[(static_cast<size_t>(r) * 64 + c) * 3];
      for (int k = 0; k < 3; ++k)
        p[k] = static_cast<uint8_t>(std::clamp(col[k] * 255.0f, 0.0f, 255.0f));
    }
  }
  return t;
}

// Appends one quad (two triangles) with per-corner uvs and a tint.
void Quad(Mesh* m, int mat, const std::array<Eigen::Vector3f, 4>& p,
          const std::array<Eigen::Vector2f, 4>& uv, const Color& tint) {
  const int v0 = static_cast<int>(m->vertices.size());
  for (int k = 0; k < 4; ++k) {
    m->vertices.push_back(p[k]);
    m->uvs.push_back(uv[k]);
    m->colors.push_back(tint);
  }
  m->faces.emplace_back(v0, v0 + 1, v0 + 2);
  m->faces.emplace_back(v0, v0 + 2, v0 + 3);
  m->face_material.push_back(mat);
  m->face_material.push_back(mat);
}

void AddBox(Mesh* m, double x0, double y0, double x1, double y1, double z0, double z1,
            int facade_mat, int roof_mat, const Color& tint, double ru, double rv) {
  auto P = [](double x, double y, double z) { return Eigen::Vector3f(x, y, z); };
  auto UV = [](double u, double v) { return Eigen::Vector2f(u, v); };
  const double tile_u = 12.0, tile_v = 12.8;  // metres per facade tile (4 windows x 4 floors)
  const double h = (z1 - z0) / tile_v;
  const std::array<std::array<double, 4>, 4> walls{
      {{x0, y0, x1, y0}, {x1, y0, x1, y1}, {x1, y1, x0, y1}, {x0, y1, x0, y0}}};
  for (const auto& w : walls) {
    const double len = std::hypot(w[2] - w[0], w[3] - w[1]) / tile_u;
    Quad(m, facade_mat,
         {P(w[0], w[1], z0), P(w[2], w[3], z0), P(w[2], w[3], z1), P(w[0], w[1], z1)},
         {UV(0, 0), UV(len, 0), UV(len, h), UV(0, h)}, tint);
  }
  const double s = 1.0 / 64.0;
  Quad(m, roof_mat, {P(x0, y0, z1), P(x1, y0, z1), P(x1, y1, z1), P(x0, y1, z1)},
       {UV(ru + x0 * s, rv + y0 * s), UV(ru + x1 * s, rv + y0 * s), UV(ru + x1 * s, rv + y1 * s),
        UV(ru + x0 * s, rv + y1 * s)},
       tint);
}

void AddTree(Mesh* m, int mat, const Tree& t) {
  // A six-sided bipyramid crown above a short trunk (hidden from above).
  const int v0 = static_cast<int>(m->vertices.size());
  const double zc = t.base + 0.4 * t.height, top = t.base + t.height,
               bottom = t.base + 0.25 * t.height;
  auto add = [&](double x, double y, double z) {
    m->vertices.emplace_back(x, y, z);
    m->uvs.emplace_back(x / 4.0, y / 4.0);
    m->colors.push_back(t.tint);
  };
  add(t.x, t.y, top);
  add(t.x, t.y, bottom);
  for (int k = 0; k < 6; ++k) {
    const double a = k * M_PI / 3 + t.x;  // per-tree rotation
    add(t.x + t.radius * std::cos(a), t.y + t.radius * std::sin(a), zc);
  }
  for (int k = 0; k < 6; ++k) {
    const int a = v0 + 2 + k, b = v0 + 2 + (k + 1) % 6;
    m->faces.emplace_back(v0, a, b);
    m->faces.emplace_back(v0 + 1, b, a);
    m->face_material.push_back(mat);
    m->face_material.push_back(mat);
  }
}

}  // namespace

void WorldOptions::Check() const {
  RIM_CHECK(style == "urban" || style == "park" || style == "mixed")
      << "world style must be urban, park or mixed, got '" << style << "'";
  RIM_CHECK(size_m >= 50 && size_m <= 20000)
      << "world size must be in [50, 20000] m, got " << size_m;
  RIM_CHECK(terrain_cell_m > 0 && terrain_cell_m <= size_m / 4)
      << "terrain cell must be in (0, size/4], got " << terrain_cell_m;
  RIM_CHECK(texel_m >= 0.02 && size_m / texel_m <= 16384)
      << "ground texture would be " << size_m / texel_m
      << " texels wide (max 16384): raise texel_m";
  RIM_CHECK_GE(variant, 0) << "variant must be >= 0";
  RIM_CHECK(changed_buildings >= 0 && changed_buildings <= 1)
      << "changed_buildings must be in [0, 1]";
}

WorldOptions WorldPreset(const std::string& area) {
  WorldOptions o;
  if (area == "train") {
    o.style = "mixed";
    o.origin = {46.5330, 6.5480, 420.0};
    o.seed = 101;
  } else if (area == "urban") {
    o.style = "urban";
    o.origin = {46.5190, 6.5660, 400.0};
    o.seed = 202;
  } else if (area == "park") {
    o.style = "park";
    o.origin = {46.5050, 6.5920, 380.0};
    o.seed = 303;
  } else {
    RIM_FAIL() << "unknown world area '" << area << "' (train, urban, park)";
  }
  return o;
}

double WorldTerrainHeight(const WorldOptions& o, double x, double y) {
  return TerrainHeight(o, x, y);
}

Mesh MakeSyntheticWorld(const WorldOptions& o) {
  o.Check();
  Layout l = MakeLayout(o);
  PlaceCars(o, &l);
  const double season = o.variant == 0 ? 0.0 : 0.35 + 0.5 * Hash01(o.seed, 0x5ea50u, o.variant);
  Mesh m;
  m.area = EnuFrame(o.origin);

  // Terrain.
  m.textures.push_back(MakeGroundTexture(o, l, season));
  const int ground = m.AddMaterial({"ground", Color::Ones(), 0, true});
  const int n = std::max(2, static_cast<int>(std::ceil(o.size_m / o.terrain_cell_m)));
  const double half = o.size_m / 2, step = o.size_m / n;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) {
      const double x = -half + i * step, y = -half + j * step;
      m.vertices.emplace_back(x, y, TerrainHeight(o, x, y));
      m.uvs.emplace_back(static_cast<float>(i) / n, static_cast<float>(j) / n);
      m.colors.push_back(Color::Ones());
    }
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const int a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      m.faces.emplace_back(a, b, d);
      m.faces.emplace_back(a, d, c);
      m.face_material.push_back(ground);
      m.face_material.push_back(ground);
    }
  }

  // Buildings.
  std::array<int, 6> facade;
  std::array<int, 4> roof;
  for (int s = 0; s < 6; ++s) {
    m.textures.push_back(MakeFacadeTexture(s, o.seed));
    facade[s] = m.AddMaterial({"facade" + std::to_string(s), Color::Ones(),
                               static_cast<int>(m.textures.size()) - 1, true});
  }
  for (int s = 0; s < 4; ++s) {
    m.textures.push_back(MakeRoofTexture(s, o.seed));
    roof[s] = m.AddMaterial(
        {"roof" + std::to_string(s), Color::Ones(), static_cast<int>(m.textures.size()) - 1, true});
  }
  for (size_t b = 0; b < l.buildings.size(); ++b) {
    Building bd = l.buildings[b];
    if (o.variant > 0 && Hash01(o.seed, 0xb1d6u, o.variant, b) < o.changed_buildings) {
      // A changed building: demolished (a third) or rebuilt to another height.
      if (Hash01(o.seed, 0xb1d7u, o.variant, b) < 0.33) continue;
      bd.height *= 0.5 + 1.1 * Hash01(o.seed, 0xb1d8u, o.variant, b);
    }
    const double top = bd.base + bd.height;
    if (bd.tiered) {
      const double split = bd.base + 0.6 * bd.height;
      AddBox(&m, bd.x0, bd.y0, bd.x1, bd.y1, bd.base, split, facade[bd.facade], roof[bd.roof],
             bd.tint, bd.roof_u, bd.roof_v);
      const double ix = 0.25 * (bd.x1 - bd.x0), iy = 0.25 * (bd.y1 - bd.y0);
      AddBox(&m, bd.x0 + ix, bd.y0 + iy, bd.x1 - ix, bd.y1 - iy, split, top,
             facade[(bd.facade + 1) % 6], roof[bd.roof], bd.tint, bd.roof_v, bd.roof_u);
    } else {
      AddBox(&m, bd.x0, bd.y0, bd.x1, bd.y1, bd.base, top, facade[bd.facade], roof[bd.roof],
             bd.tint, bd.roof_u, bd.roof_v);
    }
  }

  // Trees.
  m.textures.push_back(MakeFoliageTexture(season, o.seed));
  const int foliage =
      m.AddMaterial({"foliage", Color::Ones(), static_cast<int>(m.textures.size()) - 1, true});
  for (const Tree& t : l.trees) AddTree(&m, foliage, t);

  m.Check("synthetic world (seed " + std::to_string(o.seed) + ")");
  return m;
}

}  // namespace rim
