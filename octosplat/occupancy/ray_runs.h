// The batched ray casts shared by voxel_kernels.cpp and octree_kernels.cpp: the voxel walk along one ray
// (the stepping of reference.ray_walk) and the bookkeeping of a cast (each thread's runs of crossings,
// offsets, output tensors). What a voxel holds, when a walk stops and what a crossing reads out are the
// kernels' own. Include it after the kernel switches floating-point contraction off, so that this
// arithmetic is as plain as the kernel's; the kernels' Python loaders hash it with their sources.

#pragma once

#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace ray_runs {

// Visit the voxels a ray from O along unit D (voxel units) enters at distances <= tmax, in order from
// O's voxel: visit(x, y, z) for each; the walk stops after a voxel for which visit returns true.
template <class Visit>
inline void walk_voxels(const double* O, const double* D, double tmax, Visit&& visit) {
  constexpr double BIG = std::numeric_limits<double>::max();
  int64_t cx = int64_t(std::floor(O[0])), cy = int64_t(std::floor(O[1])), cz = int64_t(std::floor(O[2]));
  const int64_t sx = D[0] > 0.0 ? 1 : (D[0] < 0.0 ? -1 : 0);
  const int64_t sy = D[1] > 0.0 ? 1 : (D[1] < 0.0 ? -1 : 0);
  const int64_t sz = D[2] > 0.0 ? 1 : (D[2] < 0.0 ? -1 : 0);
  double tx = BIG, ty = BIG, tz = BIG, ux = BIG, uy = BIG, uz = BIG;
  if (sx != 0) tx = ((double(cx) + (sx > 0 ? 1.0 : 0.0)) - O[0]) / D[0], ux = 1.0 / std::fabs(D[0]);
  if (sy != 0) ty = ((double(cy) + (sy > 0 ? 1.0 : 0.0)) - O[1]) / D[1], uy = 1.0 / std::fabs(D[1]);
  if (sz != 0) tz = ((double(cz) + (sz > 0 ? 1.0 : 0.0)) - O[2]) / D[2], uz = 1.0 / std::fabs(D[2]);
  const int64_t cap = int64_t(3.0 * tmax) + 8;  // guards against a non-finite range
  for (int64_t n = 0; n < cap; ++n) {
    if (visit(cx, cy, cz)) break;
    const bool a01 = tx < ty, a02 = tx < tz, a12 = ty < tz;
    const bool mx = a01 && a02, my = !a01 && a12, mz = !mx && !my;
    if ((mx ? tx : (my ? ty : tz)) > tmax) break;
    cx += mx ? sx : 0, cy += my ? sy : 0, cz += mz ? sz : 0;
    tx += mx ? ux : 0.0, ty += my ? uy : 0.0, tz += mz ? uz : 0.0;
  }
}

// Cast R rays in one pass: each thread walks a contiguous range of rays into its own buffer with its own
// copy of walk (so a walker may keep a cache), walk(q, buf) appending ray q's crossings; then the
// crossings are numbered in ray order and each thread writes its part of the outputs: the centre of each
// crossing's key[3] (voxel keys, centres in metres at resolution) and, through
// fill(crossing, state, p_occ, probs) with probs its row of K, the rest. Returns offsets [R+1] int64,
// centres [V, 3] float64, state [V] int8, p_occ [V] float64 and probs [V, K] float64.
template <class Crossing, class Walk, class Fill>
std::vector<torch::Tensor> cast_runs(int64_t R, int64_t K, double resolution, int64_t threads, const Walk& walk,
                                     const Fill& fill) {
  const int nt = R > 256 ? int(std::max<int64_t>(1, threads)) : 1;
  std::vector<std::vector<Crossing>> bufs(nt);
  std::vector<int64_t> base(nt + 1, 0);
  auto offsets = torch::empty({R + 1}, torch::kInt64);
  int64_t* off = offsets.data_ptr<int64_t>();
  torch::Tensor centres, state, pocc, probs;
#pragma omp parallel num_threads(nt)
  {
#ifdef _OPENMP
    const int t = omp_get_thread_num();
#else
    const int t = 0;
#endif
    std::vector<Crossing>& buf = bufs[t];
    Walk walker = walk;
#pragma omp for schedule(static)
    for (int64_t q = 0; q < R; ++q) {
      const size_t start = buf.size();
      walker(q, buf);
      off[q + 1] = int64_t(buf.size() - start);
    }
#pragma omp single
    {
      off[0] = 0;
      for (int64_t q = 0; q < R; ++q) off[q + 1] += off[q];
      for (int i = 0; i < nt; ++i) base[i + 1] = base[i] + int64_t(bufs[i].size());
      const int64_t V = base[nt];
      centres = torch::empty({V, 3}, torch::kFloat64);
      state = torch::empty({V}, torch::kInt8);
      pocc = torch::empty({V}, torch::kFloat64);
      probs = torch::empty({V, K}, torch::kFloat64);
    }
    double* cd = centres.data_ptr<double>();
    int8_t* sd = state.data_ptr<int8_t>();
    double* pd = pocc.data_ptr<double>();
    double* qd = probs.data_ptr<double>();
    for (size_t i = 0; i < buf.size(); ++i) {
      const Crossing& x = buf[i];
      const int64_t v = base[t] + int64_t(i);
      for (int a = 0; a < 3; ++a) cd[3 * v + a] = (double(x.key[a]) + 0.5) * resolution;
      fill(x, sd[v], pd[v], qd + K * v);
    }
  }
  return {offsets, centres, state, pocc, probs};
}

}  // namespace ray_runs
