// Drone photos as a query set (docs/photos.md): `rim import-queries --photos DIR` reads each JPEG's
// EXIF and XMP (libexiv2) and writes the same queries.csv as the DJI-style CSV import (queries.h).
//
// Tags read, first match wins (XMP values are text, EXIF values rationals):
//   position   Xmp.drone-dji.GpsLatitude, Xmp.drone-dji.GpsLongitude (or the GpsLongtitude some
//              firmware writes), Xmp.drone-dji.AbsoluteAltitude; each one missing falls back to
//              Exif.GPSInfo.GPSLatitude/Ref, GPSLongitude/Ref, GPSAltitude/Ref.
//   attitude   Xmp.drone-dji.GimbalYawDegree, GimbalPitchDegree, GimbalRollDegree: the camera's
//              (gimbal's) attitude, never the aircraft's Flight*Degree.
//   intrinsics Xmp.drone-dji.CalibratedFocalLength (pixels) with CalibratedOpticalCenterX/Y
//              (pixels; the image centre when absent); else Exif.Photo.FocalLength (mm) with
//              Exif.Photo.FocalPlaneXResolution and FocalPlaneResolutionUnit (pixels per inch,
//              cm, mm or um); else Exif.Photo.FocalLengthIn35mmFilm (36 mm across the long side);
//              else the fallback the caller gives (--focal / --hfov); square pixels.
//   size       the JPEG frame header (not a tag); EXIF PixelX/YDimension, when present, must agree
//              (a resized photo's pixel intrinsics would describe another image), and
//              Exif.Image.Orientation must be 1 or absent (readers rotate other orientations).
//
// DJI's gimbal attitude convention is the project's (attitude.h, DESIGN.md "Attitude"): yaw
// clockwise from true north, pitch positive up with -90 = nadir, roll about the optical axis,
// positive = the image's right edge down; that is aerospace Z-Y-X Euler angles in North-East-Down
// with the optical axis as the body's forward axis. The pose is therefore EcefFromCamPose() of the
// position and (yaw, pitch, roll), the very function the DJI-style CSV import uses.
//
// Heights are used as written (DJI writes AbsoluteAltitude above the ellipsoid on some models and
// above the EGM96 geoid on others; EXIF GPSAltitude is nominally above sea level): an optional
// geoid grid adds the undulation N (h_ell = h + N), then a constant vertical offset is added.
//
// A photo without a pose (no position, or no gimbal attitude, or DJI's 0,0 "no fix" position) is an
// unposed query (empty pose columns: `rim localize` localizes it, `rim eval` refuses it) and is
// reported with its file and the missing tag; with require_pose it is an error. Contradictory
// values (latitude outside [-90, 90], NaN, pitch outside [-90, 90], an optical centre outside the
// image, ...) are errors naming the file and the tag.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "data/db/queries.h"
#include "data/geo/attitude.h"
#include "data/geo/camera.h"
#include "data/geo/geodesy.h"

namespace rim {

// What one photo's metadata says, as written (no geoid, no offset).
struct PhotoMetadata {
  std::string file;
  int width = 0, height = 0;  // from the JPEG frame header
  std::optional<double> lat_deg, lon_deg, height_m;
  std::string lat_tag, lon_tag, height_tag;  // the tag each value came from
  std::optional<YawPitchRoll> gimbal;
  std::optional<PinholeCamera> camera;  // intrinsics from the tags, if any
  std::string camera_tag;
  // Why there is no pose ("" when there is one): the missing tag(s), e.g.
  // "no Xmp.drone-dji.GimbalPitchDegree".
  std::string unposed_reason;
  std::string intrinsics_missing;  // the tags looked for when `camera` is empty
};

// Reads one JPEG's metadata; throws rim::Error naming the file (and the tag) when the file is not
// a readable JPEG or a value is malformed or contradictory.
PhotoMetadata ReadPhotoMetadata(const std::string& path);

struct PhotoImportOptions {
  double vertical_offset_m = 0;  // added to every height (after the geoid)
  std::string geoid_file;        // a GeographicLib geoid grid (e.g. egm96-5.pgm); "" = none
  bool require_pose = false;     // refuse photos without a pose instead of importing them unposed
  // Intrinsics for photos whose tags give none: a focal length in pixels, or a horizontal field
  // of view (at most one set); without either such a photo is an error.
  std::optional<double> fallback_focal_px, fallback_hfov_deg;
};

struct PhotoImport {
  std::vector<QueryRow> rows;  // in sorted file order; images relative to the queries.csv folder
  std::vector<std::string> unposed;  // "<file>: <reason>" for each unposed photo
  int position_from_xmp = 0, position_from_exif = 0;
};

// The JPEGs (.jpg/.jpeg, any case) under `photos_dir`, recursively, in sorted path order, as
// queries for a queries.csv at `queries_csv` (the photos must lie inside its folder, as every
// manifest path does). Query ids are the file stems; two photos with one stem are refused.
PhotoImport ImportPhotos(const std::string& photos_dir, const std::string& queries_csv,
                         const PhotoImportOptions& options);

}  // namespace rim
