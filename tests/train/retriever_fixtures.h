// Fixtures of the retriever-trainer tests (retriever_test, distributed_test): synthetic places
// written as images, and the tiny Stage-1 options they train with.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "train/retriever.h"

namespace rim::test {

// `num_places` places of `per_place` 56 x 56 PNG images "<dir>/p<k>_<i>.png": the images of one
// place share a smooth random pattern plus per-image noise; place k stands at (100 k, 0, 0).
// `seed` seeds the OpenCV generator that draws patterns and noise.
std::vector<train::Place> MakeSyntheticPlaces(const std::string& dir, int num_places, int per_place,
                                              uint64_t seed);

// Stage 1 on those places: batches of 8 images (2 per place) at 56 x 56, lr 1e-3, seed 5, quiet.
train::Stage1Options TinyStage1Options();

}  // namespace rim::test
