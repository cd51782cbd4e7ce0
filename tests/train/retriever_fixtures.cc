#include "tests/train/retriever_fixtures.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace rim::test {

std::vector<train::Place> MakeSyntheticPlaces(const std::string& dir, int num_places, int per_place,
                                              uint64_t seed) {
  std::vector<train::Place> places;
  cv::RNG rng(seed);
  for (int p = 0; p < num_places; ++p) {
    cv::Mat base(8, 8, CV_8UC3);
    rng.fill(base, cv::RNG::UNIFORM, 0, 255);
    cv::Mat big;
    cv::resize(base, big, cv::Size(56, 56), 0, 0, cv::INTER_CUBIC);
    train::Place place;
    place.id = "p" + std::to_string(p);
    place.position = Eigen::Vector3d(100.0 * p, 0, 0);
    for (int i = 0; i < per_place; ++i) {
      cv::Mat noise(56, 56, CV_8UC3);
      rng.fill(noise, cv::RNG::NORMAL, 0, 20);
      const std::string path = dir + "/" + place.id + "_" + std::to_string(i) + ".png";
      cv::imwrite(path, cv::Mat(big + noise));
      place.images.push_back(path);
    }
    places.push_back(place);
  }
  return places;
}

train::Stage1Options TinyStage1Options() {
  train::Stage1Options o;
  o.places_per_batch = 4;
  o.images_per_place = 2;
  o.height = o.width = 56;
  o.lr = 1e-3;
  o.progress = false;
  o.seed = 5;
  return o;
}

}  // namespace rim::test
