// Ground-truth dense correspondences between two rendered views (for teacher training on
// rendered correspondences; the geometry of Eq. (1)-(2) of the RIM paper).
//
// Every view of a reference database (and every simulated query) keeps its camera, its pose
// ecef_from_cam and a pixel-aligned z-depth / coordinate map. A pixel x_A of view A with depth
// d_A has the 3D point X = ecef_from_cam_A * (d_A K_A^-1 [x_A, 1]); it projects into B at
//     x_B = pi(K_B, cam_from_ecef_B * X),   with B-camera depth z_B.
// X is *visible* in B when x_B lies inside B, z_B > 0 and B's own depth at x_B agrees with z_B:
//     |D_B(x_B) - z_B| <= abs_tolerance + rel_tolerance * z_B,
// where D_B(x_B) interpolates B's depth bilinearly in *inverse depth* over the four pixel centres
// around x_B (exact on planes: 1/z is affine in image coordinates for a plane), or takes the
// depth of the pixel containing x_B when one of the four is invalid or they straddle a depth
// discontinuity. A point hidden in B by a nearer surface fails the check (occlusion).
//
// Image coordinates follow camera.h: pixel (i, j) has its centre at (i + 0.5, j + 0.5).
// No torch: this is shared by the pair sampler (`rim pairs`) and the teacher trainer.
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <vector>

#include "data/db/coord_map.h"
#include "data/geo/camera.h"
#include "data/geo/rigid3.h"

namespace rim {

// The geometry of one view at some resolution: camera, pose (world = ECEF, double) and the
// z-depth of every pixel centre (metres, NaN = no surface), row-major.
struct ViewGeometry {
  PinholeCamera camera;
  Rigid3d ecef_from_cam;
  std::vector<float> depth;

  // The coordinate map's depth at its own resolution.
  static ViewGeometry FromCoordinateMap(const CoordinateMap& map);
  // The same view resampled to width x height (the camera scaled as for a resized image): the
  // depth along each new pixel-centre ray, interpolated as described above. This is the geometry
  // of the image after cv::resize / the network's resize (both use pixel-centre alignment).
  static ViewGeometry FromCoordinateMap(const CoordinateMap& map, int width, int height);

  int width() const { return camera.width; }
  int height() const { return camera.height; }
  float Depth(int col, int row) const {
    return depth[static_cast<size_t>(row) * camera.width + col];
  }
  // Depth at continuous image coordinates (u, v) by the rule above; NaN when outside the image
  // or at an invalid pixel. `edge_ratio`: the four neighbours count as one surface when their
  // largest depth is at most (1 + edge_ratio) times their smallest.
  double InterpolatedDepth(double u, double v, double edge_ratio = 0.02) const;
  // Number of pixels with a finite depth.
  int64_t NumValid() const;
  void Check() const;  // consistent sizes, valid camera
};

struct CorrespondenceOptions {
  int stride = 1;                 // sample A's pixel centres every `stride` pixels (both axes)
  double abs_tolerance_m = 0.05;  // depth agreement needed for visibility, absolute part (m)
  double rel_tolerance = 0.005;   // ... and relative part (fraction of the depth in B)
  double edge_ratio = 0.02;       // see ViewGeometry::InterpolatedDepth
  int border_px = 0;              // x_B must be this far inside B's image (pixels)
  void Check() const;
};

// Matches of A's sampled pixel centres into B.
struct Correspondences {
  std::vector<Eigen::Vector2f> uv_a;  // pixel centres of A (image coordinates)
  std::vector<Eigen::Vector2f> uv_b;  // where they are seen in B (continuous image coordinates)
  std::vector<float> depth_b;         // z of the point in B's camera
  int64_t sampled_valid = 0;          // A's sampled pixels with a surface point
  // Fraction of A's sampled valid pixels that are visible in B (0 when A has none).
  double overlap() const {
    return sampled_valid > 0 ? static_cast<double>(uv_a.size()) / sampled_valid : 0.0;
  }
  size_t size() const { return uv_a.size(); }
};

// Dense correspondences from A to B (A's points visible in B).
Correspondences ComputeCorrespondences(const ViewGeometry& a, const ViewGeometry& b,
                                       const CorrespondenceOptions& options = {});

// Only the overlap fraction (no match lists): what the pair sampler needs.
double OverlapFraction(const ViewGeometry& a, const ViewGeometry& b,
                       const CorrespondenceOptions& options = {});

// Where the points at A's continuous image coordinates (depth interpolated from A) are seen in B:
// (*uv_b)[k] is set and visible[k] = 1 when point k is visible in B, else visible[k] = 0.
// For sub-pixel keypoints.
std::vector<uint8_t> WarpPoints(const ViewGeometry& a, const ViewGeometry& b,
                                const std::vector<Eigen::Vector2d>& uv_a,
                                std::vector<Eigen::Vector2d>* uv_b,
                                const CorrespondenceOptions& options = {});

}  // namespace rim
