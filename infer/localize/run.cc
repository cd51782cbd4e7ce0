#include "infer/localize/run.h"

#include <c10/util/Exception.h>

#include <fstream>
#include <new>

#include "data/core/check.h"
#include "data/core/progress.h"

namespace rim::localize {

std::vector<QueryResult> RunQueries(Localizer& localizer, const std::vector<QueryRow>& queries,
                                    const RunOptions& options) {
  RIM_CHECK(options.limit >= 0) << "--limit must be 0 (all queries) or more, got " << options.limit;
  std::ofstream out;
  if (!options.out.empty()) {
    out.open(options.out);
    RIM_CHECK(out) << "cannot write " << options.out;
  }
  const size_t n =
      options.limit > 0 ? std::min<size_t>(options.limit, queries.size()) : queries.size();
  std::vector<QueryResult> results;
  ProgressBar bar("localize", static_cast<int64_t>(n), options.progress);
  int ok = 0;
  for (size_t i = 0; i < n; ++i) {
    const QueryRow& q = queries[i];
    // One query's failure (a damaged coordinate map, out of memory on a huge image) is that
    // query's result, not the end of the run (issue 17).
    QueryResult r;
    try {
      r = localizer.Localize(q.id, options.queries_dir + "/" + q.image, q.camera,
                             static_cast<int64_t>(i));
    } catch (const c10::Error& e) {
      r = QueryResult();
      r.reason = std::string("failed: ") + e.what_without_backtrace();
    } catch (const std::bad_alloc&) {
      r = QueryResult();
      r.reason = "out of memory while localizing this query";
    } catch (const std::exception& e) {
      r = QueryResult();
      r.reason = std::string("failed: ") + e.what();
    }
    r.id = q.id;
    r.image = q.image;
    r.ground_truth = q.ecef_from_cam;
    ok += r.ok;
    if (out) out << ToJsonLine(r) << "\n" << std::flush;
    results.push_back(std::move(r));
    bar.Update(1, "posed=" + std::to_string(ok));
  }
  bar.Finish();
  return results;
}

eval::PoseRecord ToPoseRecord(const QueryResult& r, const ReferenceDb& db) {
  RIM_CHECK(r.ground_truth) << "query " << r.id << " has no ground-truth pose";
  const EnuFrame& area = db.area();
  eval::PoseRecord p;
  p.id = r.id;
  p.truth_enu = area.EcefToEnu(r.ground_truth->translation);
  p.truth_rotation = r.ground_truth->rotation;
  for (const auto& c : r.retrieved)
    p.retrieved_enu.push_back(area.EcefToEnu(db.views()[c.view].ecef_from_cam.translation));
  for (const auto& c : r.reranked)
    p.reranked_enu.push_back(area.EcefToEnu(db.views()[c.view].ecef_from_cam.translation));
  p.ok = r.ok;
  p.verified_inliers = r.verified_inliers;
  p.pnp_ran = r.pnp_ran;
  p.pnp_inliers = r.pnp_inliers;
  if (r.ok) {
    p.estimate_enu = area.EcefToEnu(r.ecef_from_cam.translation);
    p.estimate_rotation = r.ecef_from_cam.rotation;
  }
  return p;
}

std::vector<size_t> LatencySample(size_t available, int count) {
  RIM_CHECK_GT(available, 0) << "latency: no queries";
  RIM_CHECK_GT(count, 0) << "latency: the number of timed queries must be positive";
  std::vector<size_t> idx;
  for (int i = 0; i < count; ++i)
    idx.push_back(available >= size_t(count) ? size_t(i) * available / size_t(count)
                                             : size_t(i) % available);
  return idx;
}

std::vector<eval::LatencySummary> MeasureLatency(Localizer& localizer,
                                                 const std::vector<QueryRow>& queries,
                                                 const std::string& queries_dir,
                                                 const std::vector<int>& ks, int warmup,
                                                 int num_queries, bool progress) {
  RIM_CHECK(!queries.empty()) << "latency: no queries";
  RIM_CHECK_GE(warmup, 0) << "latency: --warmup must be >= 0";
  RIM_CHECK_GT(num_queries, 0) << "latency: --latency-queries must be positive";
  RIM_CHECK(!ks.empty()) << "latency: no K given";
  for (int k : ks) RIM_CHECK_GT(k, 0) << "latency: K must be positive";
  const std::vector<size_t> timed = LatencySample(queries.size(), num_queries);
  const int saved_k = localizer.options().top_k, saved_depth = localizer.options().retrieval_depth;
  localizer.set_retrieval_depth(0);  // the timed gallery search is the Top-K one
  std::vector<eval::LatencySummary> out;
  ProgressBar bar("latency", static_cast<int64_t>(ks.size()) * (warmup + num_queries), progress);
  for (int k : ks) {
    localizer.set_top_k(k);
    std::vector<eval::StageLatency> times;
    for (int i = 0; i < warmup + num_queries; ++i) {
      // Warm-ups run the first timed queries; then the deterministic sample, in order.
      const size_t qi = i < warmup ? timed[size_t(i) % timed.size()] : timed[size_t(i - warmup)];
      const QueryRow& q = queries[qi];
      const QueryResult r =
          localizer.Localize(q.id, queries_dir + "/" + q.image, q.camera, int64_t(qi));
      bar.Update(1, "K=" + std::to_string(k));
      if (i < warmup) continue;
      times.push_back({r.times.encode_ms, r.times.retrieval_ms, r.times.matching_ms,
                       r.times.verification_ms, r.times.pnp_ms, r.times.preprocess_ms});
    }
    out.push_back(eval::SummarizeLatency(k, times, warmup));
  }
  bar.Finish();
  localizer.set_top_k(saved_k);
  localizer.set_retrieval_depth(saved_depth);
  return out;
}

}  // namespace rim::localize
