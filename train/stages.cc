// Stage 1 (and pretraining, which is Stage 1 on places of rendered references) and Stage 2 of the
// retriever adaptation (train/retriever.h declares them): their seeded batches, their losses and
// the glue around the training loop (train/loop.h) that both share.
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>
#include <numeric>
#include <random>
#include <unordered_map>

#include "data/core/check.h"
#include "infer/core/precision.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"
#include "losses/metric_losses.h"
#include "train/common.h"
#include "train/distributed.h"
#include "train/loop.h"
#include "train/retriever.h"

namespace rim::train {
using weights::TensorMap;

namespace {

NamedParameters Named(nets::VprModel& model) {
  NamedParameters out;
  for (const auto& p : model->named_parameters()) out.emplace_back(p.key(), p.value());
  return out;
}

// Every rank starts from rank 0's parameters and buffers (before anything copies the model).
void BroadcastModel(nets::VprModel& model, DataParallel* dp) {
  if (!dp || !dp->active()) return;
  std::vector<at::Tensor> state;
  for (auto& t : model->parameters()) state.push_back(t);
  for (auto& t : model->buffers()) state.push_back(t);
  dp->Broadcast(state);
}

// What both stages share around the training loop (train/loop.h): `micro_batch_loss(m)` returns
// the loss of micro-batch m of the precomputed, seeded order of all epochs; `images_in(m)` its
// image count. The checkpoint holds "model.<key>", the stage's `meta_extra` and its extra tensors
// (save_extra / load_extra).
TrainReport RunLoop(const std::string& stage, nets::VprModel& model, int64_t num_micro_batches,
                    const TrainOptions& o, const ValidationSet& validation, TokenCache* cache,
                    const std::function<at::Tensor(int64_t)>& micro_batch_loss,
                    const std::function<int64_t(int64_t)>& images_in,
                    const std::map<std::string, std::string>& meta_extra,
                    const std::function<void(TensorMap&)>& save_extra,
                    const std::function<void(const TensorMap&)>& load_extra) {
  TrainReport report;
  const int64_t total_steps_all = (num_micro_batches + o.accumulate - 1) / o.accumulate;
  const int64_t total_steps =
      o.max_steps > 0 ? std::min<int64_t>(o.max_steps, total_steps_all) : total_steps_all;
  RIM_CHECK_GT(total_steps, 0) << stage << ": no training batches (too few samples for one batch)";
  std::vector<at::Tensor> params;
  for (auto& p : model->parameters()) {
    if (p.requires_grad()) params.push_back(p);
  }
  RIM_CHECK(!params.empty()) << stage << ": the freeze policy leaves nothing to train";
  DataParallel single;
  DataParallel& dp = o.parallel ? *o.parallel : single;
  const bool main_rank = dp.is_main();
  torch::optim::AdamW opt(params, torch::optim::AdamWOptions(o.lr).weight_decay(o.weight_decay));
  // Dropout draws from torch's default generator, which LibTorch seeds at random per process:
  // seeding it from the run's seed makes the same command give the same weights (rank 0 equals a
  // single process; other ranks get their own streams). A resume restores the saved state.
  torch::manual_seed(o.seed ^ (static_cast<uint64_t>(dp.rank()) * 0x9E3779B97F4A7C15ull));

  LoopOptions lo = LoopOptionsFrom(o, stage, total_steps);
  lo.writer = main_rank;
  if (!validation.empty() && main_rank)
    lo.validate_at = ValidateEvery(o.validate_every, total_steps);
  lo.validation_key = "recall";
  Loop loop(lo, opt, Named(model));
  LoopHooks& hooks = loop.hooks;
  hooks.load_state = [&](const weights::SafetensorsFile& ck) {
    LoadPrefixed(*model, ck.tensors, "model.");
  };
  hooks.load_extra = [&](const weights::SafetensorsFile& ck) { load_extra(ck.tensors); };
  hooks.save_state = [&](TensorMap& out, std::map<std::string, std::string>& meta) {
    out = weights::StateDict(*model).WithPrefixAdded("model.");
    for (const auto& [k, v] : meta_extra) meta[k] = v;
    meta["config"] = model->config().ToJson().dump();
  };
  hooks.save_extra = [&](TensorMap& out) { save_extra(out); };
  hooks.validate = [&](int64_t, bool final) {
    if (final) {
      report.final_recall = Validate(model, validation, o.height, o.width, cache, o.progress);
      return LoopValidation{report.final_recall};
    }
    LoopValidation v{Validate(model, validation, o.height, o.width, cache, false)};
    model->train();
    return v;
  };
  int64_t images = 0;
  double last_loss = 0;
  hooks.step = [&](int64_t step) {
    double loss_sum = 0;
    int micro = 0;
    for (int64_t m = step * o.accumulate;
         m < std::min<int64_t>((step + 1) * o.accumulate, num_micro_batches); ++m) {
      at::Tensor loss = micro_batch_loss(m);
      RIM_CHECK(std::isfinite(loss.item<double>()))
          << stage << ": loss became non-finite at step " << step;
      if (loss.requires_grad()) (loss / o.accumulate).backward();  // false: this rank had no rows
      loss_sum += loss.item<double>();
      images += images_in(m);
      ++micro;
    }
    dp.AllReduceGradients(params);  // sum of the ranks' slices = gradient of the whole batch
    if (o.on_gradients) o.on_gradients(step, params);
    last_loss = loss_sum / std::max(1, micro);
    LoopStep r;
    char postfix[64];
    std::snprintf(postfix, sizeof(postfix), "loss=%.4f", last_loss);
    r.postfix = postfix;
    r.entry = {{"loss", last_loss}, {"images_per_s", images / std::max(1e-9, loop.seconds())}};
    return r;
  };

  const int64_t start_step = loop.Begin();
  report.resumed_from = start_step;
  if (start_step == 0 && !validation.empty() && main_rank && !loop.log().Has(0, "recall")) {
    report.initial_recall = Validate(model, validation, o.height, o.width, cache, o.progress);
    loop.LogValidation(0, report.initial_recall);
  }

  model->train();
  loop.Run();
  report.steps = total_steps;
  report.final_loss = last_loss;
  report.images_per_second = images / std::max(1e-9, loop.seconds());
  report.cache_seconds = cache ? cache->seconds_encoding() : 0.0;
  if (!validation.empty() && main_rank) loop.FinalValidation();
  model->eval();
  if (!o.out_dir.empty()) {
    report.checkpoint = o.out_dir + "/" + stage + ".safetensors";
    if (main_rank)
      SaveModel(report.checkpoint, model,
                {{"stage", stage}, {"steps", std::to_string(total_steps)}});
  }
  dp.Barrier();  // the other ranks return once the final model is on disk
  return report;
}

}  // namespace

TrainReport TrainStage1(nets::VprModel& model, const std::vector<Place>& places,
                        const ValidationSet& validation, const Stage1Options& o,
                        TokenCache* cache) {
  o.Check();
  RIM_CHECK_GE(places.size(), 2) << "Stage 1 needs at least 2 places";
  const c10::Device device = o.device;
  model->to(device);
  BroadcastModel(model, o.parallel);
  const int64_t trainable = ApplyFreezePolicy(model, o.freeze);
  spdlog::info("{}: {} trainable parameters (policy {})", o.stage, trainable,
               FreezeKindName(o.freeze.kind));
  const bool use_cache = cache && o.cache_tokens && o.freeze.BackboneFrozen();
  TokenCache* c = use_cache ? cache : nullptr;

  // The frozen reference v_theta0: a deep copy of the model at the start (restored on resume).
  nets::VprModel reference(model->config());
  weights::LoadStateDict(*reference, weights::StateDict(*model));
  reference->to(device);
  reference->eval();
  for (auto& p : reference->parameters()) p.set_requires_grad(false);

  // Seeded batch order of all epochs: places shuffled, each contributes images_per_place images
  // (the anchor plus positives drawn without replacement, cycling when it has fewer).
  const int places_per_batch = o.places_per_batch;
  std::mt19937_64 rng(o.seed);
  std::vector<std::vector<std::string>> batches;
  std::vector<std::vector<int64_t>> labels;
  for (int e = 0; e < o.epochs; ++e) {
    std::vector<size_t> order(places.size());
    std::iota(order.begin(), order.end(), 0);
    std::shuffle(order.begin(), order.end(), rng);
    for (size_t b = 0; b + size_t(places_per_batch) <= order.size();
         b += size_t(places_per_batch)) {
      std::vector<std::string> imgs;
      std::vector<int64_t> lab;
      for (int k = 0; k < places_per_batch; ++k) {
        const Place& p = places[order[b + size_t(k)]];
        RIM_CHECK_GE(p.images.size(), 2) << "place " << p.id << " has no positive";
        std::vector<std::string> pos(p.images.begin() + 1, p.images.end());
        std::shuffle(pos.begin(), pos.end(), rng);
        imgs.push_back(p.images[0]);
        lab.push_back(int64_t(order[b + size_t(k)]));
        for (int j = 1; j < o.images_per_place; ++j) {
          imgs.push_back(pos[size_t(j - 1) % pos.size()]);
          lab.push_back(int64_t(order[b + size_t(k)]));
        }
      }
      batches.push_back(std::move(imgs));
      labels.push_back(std::move(lab));
    }
  }
  DataParallel single;
  DataParallel& dp = o.parallel ? *o.parallel : single;
  // This rank's share of a batch (all of it in a single process).
  auto local_share = [&](const std::vector<std::string>& imgs) {
    const auto [b, e] = dp.Share(int64_t(imgs.size()));
    return std::vector<std::string>(imgs.begin() + b, imgs.begin() + e);
  };
  if (c) {
    // Every image of the places (a single process), or this rank's shares of the batches.
    std::vector<std::string> all;
    if (!dp.active()) {
      for (const auto& p : places) all.insert(all.end(), p.images.begin(), p.images.end());
    }
    for (const auto& batch : batches) {
      if (!dp.active()) break;
      const auto mine = local_share(batch);
      all.insert(all.end(), mine.begin(), mine.end());
    }
    c->Add(all, 8, o.progress && dp.is_main());
  }
  losses::MultiSimilarityOptions ms;
  ms.alpha = o.ms_alpha;
  ms.beta = o.ms_beta;
  ms.base = o.ms_base;
  ms.miner_epsilon = o.miner_epsilon;

  // v_theta0 never changes: each image's reference descriptor is computed once (float32) and
  // reused by later epochs. With a frozen backbone but no token cache, one backbone pass per
  // batch feeds both aggregators.
  std::unordered_map<std::string, at::Tensor> reference_descriptors;
  auto micro = [&](int64_t m) {
    const auto imgs = local_share(batches[size_t(m)]);
    at::Tensor lab = torch::tensor(labels[size_t(m)], torch::kLong);
    at::Tensor v;
    nets::BackboneOutput shared;
    const Precision precision = o.precision;
    if (!c && o.freeze.BackboneFrozen()) {
      AutocastGuard autocast(precision, device);
      {
        torch::NoGradGuard ng;
        shared = model->backbone()->forward(LoadImageBatch(imgs, o.height, o.width).to(device));
      }
      v = model->aggregator()->forward(shared.features, shared.token).to(torch::kFloat32);
    } else {
      v = BatchDescriptors(model, imgs, o.height, o.width, c, device, precision);
    }
    v = dp.AllGather(v);  // the whole batch's descriptors; gradients reach this rank's slice only
    at::Tensor loss = losses::MultiSimilarityLossWithMiner(v, lab.to(device), ms);
    if (o.lambda_d > 0) {
      std::vector<std::string> missing;
      for (const auto& name : imgs) {
        if (!reference_descriptors.count(name)) missing.push_back(name);
      }
      if (!missing.empty()) {
        torch::NoGradGuard ng;
        at::Tensor v0_new;
        if (shared.features.defined() && missing.size() == imgs.size()) {
          AutocastGuard autocast(precision, device);
          v0_new =
              reference->aggregator()->forward(shared.features, shared.token).to(torch::kFloat32);
        } else {
          v0_new = BatchDescriptors(reference, missing, o.height, o.width, c, device, precision);
        }
        for (size_t i = 0; i < missing.size(); ++i)
          reference_descriptors[missing[i]] = v0_new[long(i)];
      }
      std::vector<at::Tensor> v0;
      for (const auto& name : imgs) v0.push_back(reference_descriptors.at(name));
      loss =
          loss + losses::DescriptorSelfDistillation(v, dp.AllGather(torch::stack(v0)), o.lambda_d);
    }
    return loss;
  };
  std::map<std::string, std::string> meta = {{"lambda_d", std::to_string(o.lambda_d)}};
  // The reference descriptors travel with the checkpoint: recomputing them after a resume in
  // other batch compositions would change them in the last bits and break bitwise resumption.
  std::vector<std::string> image_list;
  std::unordered_map<std::string, size_t> image_index;
  for (const auto& p : places) {
    for (const auto& img : p.images) {
      if (image_index.emplace(img, image_list.size()).second) image_list.push_back(img);
    }
  }
  auto save_extra = [&](TensorMap& out) {
    if (o.lambda_d <= 0) return;  // no self-distillation: the reference is never used
    const TensorMap state = weights::StateDict(*reference);
    for (const auto& [k, t] : state.items()) out.Set("reference." + k, t);
    for (const auto& [name, d] : reference_descriptors) {
      out.Set("reference_descriptor." + std::to_string(image_index.at(name)), d);
    }
  };
  auto load_extra = [&](const TensorMap& in) {
    if (o.lambda_d <= 0) return;
    LoadPrefixed(*reference, in, "reference.");
    const std::string prefix = "reference_descriptor.";
    for (const auto& [k, t] : in.items()) {
      if (!StartsWith(k, prefix)) continue;
      const size_t i = std::stoul(k.substr(prefix.size()));
      RIM_CHECK_LT(i, image_list.size())
          << "checkpoint reference descriptor " << i << " does not fit these places";
      reference_descriptors[image_list[i]] = t.to(device);
    }
  };
  return RunLoop(
      o.stage, model, int64_t(batches.size()), o, validation, c, micro,
      [&](int64_t m) { return int64_t(batches[size_t(m)].size()); }, meta, save_extra, load_extra);
}

TrainReport TrainStage2(nets::VprModel& model, const std::vector<TripletImages>& triplets,
                        const ValidationSet& validation, const Stage2Options& o,
                        TokenCache* cache) {
  o.Check();
  RIM_CHECK(!triplets.empty()) << "Stage 2 needs mined triplets, got none";
  const c10::Device device = o.device;
  model->to(device);
  BroadcastModel(model, o.parallel);
  const int64_t trainable = ApplyFreezePolicy(model, o.freeze);
  spdlog::info("stage2: {} trainable parameters (policy {}), {} triplets x{}", trainable,
               FreezeKindName(o.freeze.kind), triplets.size(), o.oversample);
  const bool use_cache = cache && o.cache_tokens && o.freeze.BackboneFrozen();
  TokenCache* c = use_cache ? cache : nullptr;
  std::mt19937_64 rng(o.seed);
  std::vector<size_t> pool;
  for (int e = 0; e < o.epochs; ++e) {
    std::vector<size_t> epoch;
    for (int r = 0; r < o.oversample; ++r)
      for (size_t i = 0; i < triplets.size(); ++i) epoch.push_back(i);
    std::shuffle(epoch.begin(), epoch.end(), rng);
    pool.insert(pool.end(), epoch.begin(), epoch.end());
  }
  const int64_t num_batches = int64_t((pool.size() + size_t(o.batch) - 1) / size_t(o.batch));
  DataParallel single;
  DataParallel& dp = o.parallel ? *o.parallel : single;
  // This rank's share [begin, end) of batch m's triplets in the pool.
  auto share = [&](int64_t m) {
    const size_t b0 = size_t(m) * size_t(o.batch),
                 b1 = std::min(pool.size(), size_t(m + 1) * size_t(o.batch));
    const auto [lo, hi] = dp.Share(int64_t(b1 - b0));
    return std::make_pair(b0 + size_t(lo), b0 + size_t(hi));
  };
  if (c) {
    std::vector<std::string> all;
    for (int64_t m = 0; m < num_batches; ++m) {
      const auto [lo, hi] = share(m);
      for (size_t i = lo; i < hi; ++i) {
        const auto& t = triplets[pool[i]];
        all.insert(all.end(), {t.anchor, t.positive, t.negative});
      }
    }
    c->Add(all, 8, o.progress && dp.is_main());
  }
  auto micro = [&](int64_t m) {
    std::vector<std::string> a, p, n;
    const auto [lo, hi] = share(m);
    for (size_t i = lo; i < hi; ++i) {
      a.push_back(triplets[pool[i]].anchor);
      p.push_back(triplets[pool[i]].positive);
      n.push_back(triplets[pool[i]].negative);
    }
    std::vector<std::string> all = a;
    all.insert(all.end(), p.begin(), p.end());
    all.insert(all.end(), n.begin(), n.end());
    // A rank whose share of a short last batch is empty contributes no rows (and no gradient).
    at::Tensor v = all.empty()
                       ? torch::zeros({0, model->config().aggregator.DescriptorDim()},
                                      torch::TensorOptions().device(device))
                       : BatchDescriptors(model, all, o.height, o.width, c, device, o.precision);
    const int64_t b = int64_t(a.size());
    // Gathered per role, so every rank evaluates the mean over the whole batch's triplets.
    return losses::TripletMarginLoss(dp.AllGather(v.narrow(0, 0, b)),
                                     dp.AllGather(v.narrow(0, b, b)),
                                     dp.AllGather(v.narrow(0, 2 * b, b)), o.margin);
  };
  auto images_in = [&](int64_t m) {
    return 3 * std::min<int64_t>(o.batch, int64_t(pool.size()) - m * o.batch);
  };
  return RunLoop(
      "stage2", model, num_batches, o, validation, c, micro, images_in,
      {{"margin", std::to_string(o.margin)}}, [](TensorMap&) {}, [](const TensorMap&) {});
}

}  // namespace rim::train
