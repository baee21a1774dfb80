// Compiled CPU kernels of the semantic voxel map: frame end-voxel collection, ray marking, updates, casting.
//
// Each function has a pure-Python twin in reference.py; tests compare them bit for bit, so the arithmetic
// here is plain IEEE double/float in a fixed order (floating-point contraction is switched off below).
// Voxel keys are floor(coordinate / resolution); all ray maths runs in voxel units. Storage is blocked:
// a dense grid of block ids (-1: not allocated) over the map's extent, and pools of B^3 voxels per block.

#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <vector>

#if defined(__clang__)
#pragma clang fp contract(off)
#elif defined(__GNUC__)
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
#endif

#include "ray_runs.h"

namespace {

constexpr int64_t KEY_OFFSET = int64_t(1) << 20;  // packed keys hold |key| < 2^20 per axis
constexpr int64_t KEY_MASK = (int64_t(1) << 21) - 1;
constexpr double BIG = std::numeric_limits<double>::max();

inline int64_t pack_key(int64_t i, int64_t j, int64_t k) {
  return ((i + KEY_OFFSET) << 42) | ((j + KEY_OFFSET) << 21) | (k + KEY_OFFSET);
}

inline void unpack_key(int64_t p, int64_t* key) {
  key[0] = ((p >> 42) & KEY_MASK) - KEY_OFFSET;
  key[1] = ((p >> 21) & KEY_MASK) - KEY_OFFSET;
  key[2] = (p & KEY_MASK) - KEY_OFFSET;
}

// The block grid and the clip box [lo, hi) of voxel keys that may be touched.
struct Grid {
  int32_t* block_index;
  int64_t dims[3];
  int64_t origin[3];  // block coordinates of grid cell (0, 0, 0)
  int shift;          // log2 of the block size B
  int64_t mask;       // B - 1
  int64_t lo[3];
  int64_t hi[3];

  // Flat grid cell of voxel key (i, j, k), or -1 outside the clip box.
  inline int64_t cell(int64_t i, int64_t j, int64_t k) const {
    if (i < lo[0] || i >= hi[0] || j < lo[1] || j >= hi[1] || k < lo[2] || k >= hi[2]) return -1;
    const int64_t bx = (i >> shift) - origin[0], by = (j >> shift) - origin[1], bz = (k >> shift) - origin[2];
    return (bx * dims[1] + by) * dims[2] + bz;
  }

  // Pool index of voxel (i, j, k): -1 outside the clip box, -2 when its block is not allocated.
  inline int64_t index(int64_t i, int64_t j, int64_t k) const {
    const int64_t c = cell(i, j, k);
    if (c < 0) return -1;
    const int32_t b = __atomic_load_n(block_index + c, __ATOMIC_ACQUIRE);
    if (b < 0) return -2;
    return (int64_t(b) << (3 * shift)) + local(i, j, k);
  }

  inline int64_t local(int64_t i, int64_t j, int64_t k) const {
    return ((((i & mask) << shift) + (j & mask)) << shift) + (k & mask);
  }
};

// The voxel pool: per voxel C float32 class log-odds followed by an int32 stamp (one cache access).
struct Pool {
  float* data;
  int64_t C;
  inline float* h(int64_t idx) const { return data + idx * (C + 1); }
  inline int32_t* stamp(int64_t idx) const { return reinterpret_cast<int32_t*>(data + idx * (C + 1) + C); }
};

Pool make_pool(const torch::Tensor& pool) {
  TORCH_CHECK(pool.dim() == 2 && pool.scalar_type() == torch::kFloat32 && pool.is_contiguous(),
              "pool must be contiguous float32 [P, C + 1]");
  return Pool{pool.data_ptr<float>(), pool.size(1) - 1};
}

// Claim voxel idx for this frame in the visit bitmap: true for the first claim only.
inline bool claim(uint64_t* visits, int64_t idx) {
  uint64_t* word = visits + (idx >> 6);
  const uint64_t bit = uint64_t(1) << (idx & 63);
  if (__atomic_load_n(word, __ATOMIC_RELAXED) & bit) return false;
  return !(__atomic_fetch_or(word, bit, __ATOMIC_RELAXED) & bit);
}

// Allocates blocks on first touch during one apply_frame call. A new block gets the prior in every
// class and stamp 0 before its id is published, so other threads never see it half-initialised.
struct Allocator {
  int32_t* block_index;
  int64_t* block_coords;  // [capacity, 3]
  uint64_t* visits;       // [capacity * B^3 / 64] bit per voxel: updated in this frame
  Pool pool;
  int64_t count;
  int64_t capacity;
  int64_t voxels;  // B^3
  float prior;
  bool overflow = false;

  // Pool index of voxel (i, j, k), allocating its block: -1 outside the clip box or when full.
  inline int64_t index(const Grid& g, int64_t i, int64_t j, int64_t k) {
    const int64_t c = g.cell(i, j, k);
    if (c < 0) return -1;
    int32_t b = __atomic_load_n(block_index + c, __ATOMIC_ACQUIRE);
    if (b < 0) b = allocate(g, c);
    if (b < 0) return -1;
    return (int64_t(b) << (3 * g.shift)) + g.local(i, j, k);
  }

  int32_t allocate(const Grid& g, int64_t c) {
    int32_t b;
#pragma omp critical(octosplat_voxel_alloc)
    {
      b = __atomic_load_n(block_index + c, __ATOMIC_ACQUIRE);
      if (b < 0) {
        if (count < capacity) {
          b = int32_t(count++);
          const int64_t plane = g.dims[1] * g.dims[2];
          block_coords[3 * b] = c / plane + g.origin[0];
          block_coords[3 * b + 1] = (c % plane) / g.dims[2] + g.origin[1];
          block_coords[3 * b + 2] = c % g.dims[2] + g.origin[2];
          for (int64_t v = int64_t(b) * voxels, e = v + voxels; v < e; ++v) {
            float* hv = pool.h(v);
            for (int64_t c = 0; c < pool.C; ++c) hv[c] = prior;
            *pool.stamp(v) = 0;
          }
          std::fill(visits + int64_t(b) * (voxels / 64), visits + (int64_t(b) + 1) * (voxels / 64), uint64_t(0));
          __atomic_store_n(block_index + c, b, __ATOMIC_RELEASE);
        } else {
          overflow = true;
        }
      }
    }
    return b;
  }
};

Grid make_grid(const torch::Tensor& block_index, const torch::Tensor& meta) {
  // meta: int64 [10] = origin[3], shift, lo[3], hi[3]
  TORCH_CHECK(block_index.dim() == 3 && block_index.scalar_type() == torch::kInt32 && block_index.is_contiguous(),
              "block_index must be a contiguous int32 [gx, gy, gz] tensor");
  TORCH_CHECK(meta.numel() == 10 && meta.scalar_type() == torch::kInt64, "grid meta must be int64 [10]");
  const int64_t* m = meta.data_ptr<int64_t>();
  Grid g;
  g.block_index = block_index.data_ptr<int32_t>();
  for (int a = 0; a < 3; ++a) {
    g.dims[a] = block_index.size(a);
    g.origin[a] = m[a];
    g.lo[a] = m[4 + a];
    g.hi[a] = m[7 + a];
  }
  g.shift = int(m[3]);
  g.mask = (int64_t(1) << g.shift) - 1;
  return g;
}

// Amanatides-Woo traversal of the segment from O to E (voxel units), in OctoMap's computeRayKeys order:
// the origin voxel first, the voxel containing E excluded, stop where the segment is left.
template <class Visit>
inline void segment_keys(const double* O, const double* E, Visit&& visit) {
  // scalars rather than arrays indexed by the stepping axis, so everything stays in registers
  int64_t cx = int64_t(std::floor(O[0])), cy = int64_t(std::floor(O[1])), cz = int64_t(std::floor(O[2]));
  const int64_t ex = int64_t(std::floor(E[0])), ey = int64_t(std::floor(E[1])), ez = int64_t(std::floor(E[2]));
  if (cx == ex && cy == ey && cz == ez) return;
  double dx = E[0] - O[0], dy = E[1] - O[1], dz = E[2] - O[2];
  const double len = std::sqrt((dx * dx + dy * dy) + dz * dz);
  dx = dx / len, dy = dy / len, dz = dz / len;
  const int64_t sx = dx > 0.0 ? 1 : (dx < 0.0 ? -1 : 0);
  const int64_t sy = dy > 0.0 ? 1 : (dy < 0.0 ? -1 : 0);
  const int64_t sz = dz > 0.0 ? 1 : (dz < 0.0 ? -1 : 0);
  double tx = BIG, ty = BIG, tz = BIG, ux = BIG, uy = BIG, uz = BIG;
  if (sx != 0) tx = ((double(cx) + (sx > 0 ? 1.0 : 0.0)) - O[0]) / dx, ux = 1.0 / std::fabs(dx);
  if (sy != 0) ty = ((double(cy) + (sy > 0 ? 1.0 : 0.0)) - O[1]) / dy, uy = 1.0 / std::fabs(dy);
  if (sz != 0) tz = ((double(cz) + (sz > 0 ? 1.0 : 0.0)) - O[2]) / dz, uz = 1.0 / std::fabs(dz);
  visit(cx, cy, cz);
  const int64_t cap = int64_t(3.0 * len) + 8;  // a segment crosses at most 3 * len + 3 voxels
  for (int64_t n = 0; n < cap; ++n) {
    // the axis of the smallest crossing distance, ties broken as OctoMap does (strict comparisons)
    const bool a01 = tx < ty, a02 = tx < tz, a12 = ty < tz;
    const bool mx = a01 && a02, my = !a01 && a12, mz = !mx && !my;
    cx += mx ? sx : 0, cy += my ? sy : 0, cz += mz ? sz : 0;
    tx += mx ? ux : 0.0, ty += my ? uy : 0.0, tz += mz ? uz : 0.0;
    if (cx == ex && cy == ey && cz == ez) break;
    if (std::min(std::min(tx, ty), tz) > len) break;
    visit(cx, cy, cz);
  }
}

// End point (voxel units) of the ray of an end voxel: its centre for a hit, else the point at range R
// on the way to its centre (OctoMap's truncated ray).
inline void ray_end(const double* O, const int64_t* key, bool hit, double R, double* E) {
  double c[3] = {double(key[0]) + 0.5, double(key[1]) + 0.5, double(key[2]) + 0.5};
  if (hit) {
    E[0] = c[0], E[1] = c[1], E[2] = c[2];
    return;
  }
  const double dv[3] = {c[0] - O[0], c[1] - O[1], c[2] - O[2]};
  const double len = std::sqrt((dv[0] * dv[0] + dv[1] * dv[1]) + dv[2] * dv[2]);
  for (int a = 0; a < 3; ++a) E[a] = O[a] + (dv[a] / len) * R;
}

// Open-addressing hash from packed key to slot id. It starts small and doubles at half load: a frame
// has far fewer distinct end voxels than key changes along its pixel rows, and a table that fits in
// cache is what keeps the lookups cheap.
struct KeyTable {
  struct Entry {
    int64_t key;
    int32_t slot;
  };
  std::vector<Entry> entries;
  int64_t mask;
  int64_t count = 0;
  int bits;
  explicit KeyTable(int64_t expected) {
    int64_t cap = 16;
    bits = 4;
    while (cap < 2 * expected) cap <<= 1, ++bits;
    entries.assign(cap, Entry{-1, -1});
    mask = cap - 1;
  }
  inline int64_t home(int64_t key) const {
    const uint64_t h = uint64_t(key) * 0x9E3779B97F4A7C15ull;  // Fibonacci hashing: keep the top bits
    return int64_t(h >> (64 - bits));
  }
  void grow() {
    std::vector<Entry> old(entries.size() * 2, Entry{-1, -1});
    old.swap(entries);
    ++bits;
    mask = int64_t(entries.size()) - 1;
    for (const Entry& e : old) {
      if (e.key == -1) continue;
      int64_t pos = home(e.key);
      while (entries[pos].key != -1) pos = (pos + 1) & mask;
      entries[pos] = e;
    }
  }
  // Slot of `key`, inserting `next` when absent (then *inserted = true).
  inline int32_t find_or_insert(int64_t key, int32_t next, bool* inserted) {
    int64_t pos = home(key);
    while (true) {
      Entry& e = entries[pos];
      if (e.key == key) {
        *inserted = false;
        return e.slot;
      }
      if (e.key == -1) {
        if (2 * (count + 1) > int64_t(entries.size())) {
          grow();
          return find_or_insert(key, next, inserted);
        }
        e.key = key;
        e.slot = next;
        ++count;
        *inserted = true;
        return next;
      }
      pos = (pos + 1) & mask;
    }
  }
};

// Classify one world point p (metres): kind 0 invalid, 1 hit (its voxel centre lies within range R of the
// origin O, both in voxel units), 2 beyond range (its ray stops at R). A finite point too far away to have a
// key is keyed by the voxel where its ray reaches R instead (same ray, up to a fraction of a voxel).
inline int8_t classify(const double* p, const double* O, double inv_res, double R, int64_t* packed) {
  int64_t key[3];
  double P[3];
  bool representable = true;
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(p[a])) return 0;
    P[a] = p[a] * inv_res;
    representable = representable && std::fabs(P[a]) < double(KEY_OFFSET - 2);
  }
  if (!representable) {
    double dv[3], scale = 0.0;
    for (int a = 0; a < 3; ++a) {
      dv[a] = P[a] - O[a];
      scale = std::max(scale, std::fabs(dv[a]));
    }
    if (!(scale > 0.0 && std::isfinite(scale))) return 0;
    for (int a = 0; a < 3; ++a) dv[a] = dv[a] / scale;
    const double n = std::sqrt((dv[0] * dv[0] + dv[1] * dv[1]) + dv[2] * dv[2]);
    for (int a = 0; a < 3; ++a) key[a] = int64_t(std::floor(O[a] + (dv[a] / n) * R));
    *packed = pack_key(key[0], key[1], key[2]);
    return 2;
  }
  double r2 = 0.0;
  for (int a = 0; a < 3; ++a) {
    key[a] = int64_t(std::floor(P[a]));
    const double c = (double(key[a]) + 0.5) - O[a];
    r2 = r2 + c * c;
  }
  *packed = pack_key(key[0], key[1], key[2]);
  return r2 <= R * R ? 1 : 2;
}

// Per-point classification of a frame, filled in parallel by the callers.
// The buffers live on between calls (per calling thread), so a frame does not pay fresh page faults.
struct PointKeys {
  std::unique_ptr<int64_t[]> packed;
  std::unique_ptr<int8_t[]> kind;
  int64_t n = 0, capacity = 0;
  void resize(int64_t count) {
    if (count > capacity) {
      packed.reset(new int64_t[count]);
      kind.reset(new int8_t[count]);
      capacity = count;
    }
    n = count;
  }
};

PointKeys& point_keys(int64_t count) {
  thread_local PointKeys buffers;
  buffers.resize(count);
  return buffers;
}

// Fixed-point weight of one label vote: confidence in units of 2^-16, so vote sums are exact integers and
// do not depend on the order (or the threads) that add them.
inline int64_t vote_weight(const float* conf, int64_t idx) {
  return conf != nullptr ? int64_t(std::floor(double(conf[idx]) * 65536.0 + 0.5)) : int64_t(65536);
}

// End voxels of one contiguous range of points, in first-appearance order.
struct Stripe {
  std::vector<int64_t> keys;
  std::vector<int64_t> votes;  // [size * C]
  std::vector<int32_t> hits;
  int64_t valid = 0, beyond = 0;

  void collect(const PointKeys& pk, int64_t begin, int64_t end, const int64_t* labels, const float* conf,
               int64_t C) {
    const int64_t* packed = pk.packed.get();
    const int8_t* kind = pk.kind.get();
    int64_t changes = 0, last = -1;
    for (int64_t idx = begin; idx < end; ++idx) {
      if (kind[idx] == 0) continue;
      ++valid;
      beyond += kind[idx] == 2;
      if (packed[idx] != last) ++changes;
      last = packed[idx];
    }
    KeyTable table(std::min<int64_t>(changes, 2048));  // grows as needed
    keys.reserve(changes);
    last = -1;
    int32_t slot = -1;
    for (int64_t idx = begin; idx < end; ++idx) {
      if (kind[idx] == 0) continue;
      if (packed[idx] != last) {
        bool inserted = false;
        slot = table.find_or_insert(packed[idx], int32_t(keys.size()), &inserted);
        if (inserted) {
          keys.push_back(packed[idx]);
          votes.resize(votes.size() + C, 0);
          hits.push_back(0);
        }
        last = packed[idx];
      }
      if (kind[idx] == 1) {
        hits[slot] += 1;
        if (labels != nullptr) votes[int64_t(slot) * C + labels[idx]] += vote_weight(conf, idx);
      }
    }
  }
};

// Deduplicate end voxels over all points. Stripes of points are deduplicated in parallel and merged in
// order, which yields the same slots, in the same (first-appearance) order, as one serial pass. Also
// returns the voxel box [lo, hi) that holds every ray of the frame (plus a one-voxel margin).
std::vector<torch::Tensor> collect_ends(const PointKeys& pk, const int64_t* labels, const float* conf,
                                        int64_t C, const double* O, double R, double shared_start,
                                        int64_t threads) {
  const int64_t n = pk.n;
  const int T = int(std::max<int64_t>(1, std::min<int64_t>(threads, n / 50000)));
  std::vector<Stripe> stripes(T);
#pragma omp parallel for num_threads(T) schedule(static, 1) if (T > 1)
  for (int t = 0; t < T; ++t) stripes[t].collect(pk, n * t / T, n * (t + 1) / T, labels, conf, C);
  int64_t total = 0, valid = 0, beyond = 0;
  for (const Stripe& st : stripes) total += int64_t(st.keys.size()), valid += st.valid, beyond += st.beyond;
  Stripe merged;
  merged.keys.reserve(total);
  merged.votes.reserve(total * C);
  merged.hits.reserve(total);
  if (T == 1) {
    merged = std::move(stripes[0]);
  } else {
    KeyTable table(total);
    for (const Stripe& st : stripes) {
      for (size_t i = 0; i < st.keys.size(); ++i) {
        bool inserted = false;
        const int32_t slot = table.find_or_insert(st.keys[i], int32_t(merged.keys.size()), &inserted);
        if (inserted) {
          merged.keys.push_back(st.keys[i]);
          merged.votes.insert(merged.votes.end(), st.votes.begin() + i * C, st.votes.begin() + (i + 1) * C);
          merged.hits.push_back(st.hits[i]);
        } else {
          for (int64_t c = 0; c < C; ++c) merged.votes[int64_t(slot) * C + c] += st.votes[i * C + c];
          merged.hits[slot] += st.hits[i];
        }
      }
    }
  }
  const int64_t m = int64_t(merged.keys.size());
  auto keys_t = torch::empty({m, 3}, torch::kInt64);
  auto votes_t = torch::zeros({m, C}, torch::kInt64);
  auto hits_t = torch::empty({m}, torch::kInt32);
  auto stats_t = torch::empty({9}, torch::kInt64);
  auto start_t = torch::zeros({m}, torch::kFloat64);
  int64_t* kd = keys_t.data_ptr<int64_t>();
  int64_t* st = stats_t.data_ptr<int64_t>();
  double* start = start_t.data_ptr<double>();
  for (int a = 0; a < 3; ++a) st[3 + a] = st[6 + a] = int64_t(std::floor(O[a]));
  KeyTable ends(shared_start > 0.0 ? m : 0);
  for (int64_t s = 0; s < m; ++s) {
    int64_t* key = kd + 3 * s;
    unpack_key(merged.keys[s], key);
    double E[3];
    ray_end(O, key, merged.hits[s] > 0, R, E);
    int64_t e[3];
    for (int a = 0; a < 3; ++a) {
      e[a] = int64_t(std::floor(E[a]));
      st[3 + a] = std::min(st[3 + a], e[a]);
      st[6 + a] = std::max(st[6 + a], e[a]);
    }
    if (shared_start > 0.0 && merged.hits[s] <= 0) {
      bool first = false;
      ends.find_or_insert(pack_key(e[0], e[1], e[2]), 0, &first);
      if (!first) start[s] = shared_start;
    }
  }
  for (int a = 0; a < 3; ++a) st[3 + a] -= 1, st[6 + a] += 2;
  if (m > 0) {
    std::copy(merged.votes.begin(), merged.votes.end(), votes_t.data_ptr<int64_t>());
    std::copy(merged.hits.begin(), merged.hits.end(), hits_t.data_ptr<int32_t>());
  }
  st[0] = valid;
  st[1] = n - valid;
  st[2] = beyond;
  return {keys_t, votes_t, hits_t, stats_t, start_t};
}

const int64_t* optional_labels(const torch::Tensor& t, int64_t n) {
  if (t.numel() == 0) return nullptr;
  TORCH_CHECK(t.numel() == n && t.scalar_type() == torch::kInt64 && t.is_contiguous(), "labels: int64, one per point");
  return t.data_ptr<int64_t>();
}

const float* optional_conf(const torch::Tensor& t, int64_t n) {
  if (t.numel() == 0) return nullptr;
  TORCH_CHECK(t.numel() == n && t.scalar_type() == torch::kFloat32 && t.is_contiguous(), "confidence: float32");
  return t.data_ptr<float>();
}

}  // namespace

// End voxels of a depth image: T [16] row-major T_world_cam, K [4] = fx, fy, cx, cy.
std::vector<torch::Tensor> frame_ends_depth(torch::Tensor depth, torch::Tensor labels, torch::Tensor conf,
                                            torch::Tensor K, torch::Tensor T, double inv_res, double max_range,
                                            int64_t num_classes, double shared_start, int64_t threads) {
  TORCH_CHECK(depth.dim() == 2 && depth.scalar_type() == torch::kFloat32 && depth.is_contiguous(),
              "depth must be contiguous float32 [H, W]");
  TORCH_CHECK(K.numel() == 4 && K.scalar_type() == torch::kFloat64, "K must be float64 [4]");
  TORCH_CHECK(T.numel() == 16 && T.scalar_type() == torch::kFloat64, "T must be float64 [16]");
  const int64_t H = depth.size(0), W = depth.size(1), n = H * W;
  const float* dp = depth.data_ptr<float>();
  const double* k = K.data_ptr<double>();
  const double* t = T.data_ptr<double>();
  const double o[3] = {t[3], t[7], t[11]};
  const double O[3] = {o[0] * inv_res, o[1] * inv_res, o[2] * inv_res};
  const double R = max_range * inv_res;
  std::vector<double> xs(W);
  for (int64_t u = 0; u < W; ++u) xs[u] = ((double(u) + 0.5) - k[2]) / k[0];
  PointKeys& pk = point_keys(n);
#pragma omp parallel for num_threads(threads) schedule(static) if (n > 20000)
  for (int64_t v = 0; v < H; ++v) {
    const double ys = ((double(v) + 0.5) - k[3]) / k[1];
    for (int64_t u = 0; u < W; ++u) {
      const int64_t idx = v * W + u;
      const float zf = dp[idx];
      if (!(std::isfinite(zf) && zf > 0.0f)) {
        pk.kind[idx] = 0;
        continue;
      }
      const double z = double(zf);
      const double x = xs[u] * z, y = ys * z;
      double p[3];
      for (int a = 0; a < 3; ++a) p[a] = o[a] + ((t[4 * a] * x + t[4 * a + 1] * y) + t[4 * a + 2] * z);
      pk.kind[idx] = classify(p, O, inv_res, R, &pk.packed[idx]);
    }
  }
  return collect_ends(pk, optional_labels(labels, n), optional_conf(conf, n), num_classes, O, R, shared_start, threads);
}

// End voxels of a world point cloud [N, 3] seen from `origin` [3].
std::vector<torch::Tensor> frame_ends_points(torch::Tensor points, torch::Tensor origin, torch::Tensor labels,
                                             torch::Tensor conf, double inv_res, double max_range,
                                             int64_t num_classes, double shared_start, int64_t threads) {
  TORCH_CHECK(points.dim() == 2 && points.size(1) == 3 && points.scalar_type() == torch::kFloat64 &&
                  points.is_contiguous(),
              "points must be contiguous float64 [N, 3]");
  TORCH_CHECK(origin.numel() == 3 && origin.scalar_type() == torch::kFloat64, "origin must be float64 [3]");
  const int64_t n = points.size(0);
  const double* pp = points.data_ptr<double>();
  const double* op = origin.data_ptr<double>();
  const double O[3] = {op[0] * inv_res, op[1] * inv_res, op[2] * inv_res};
  const double R = max_range * inv_res;
  PointKeys& pk = point_keys(n);
#pragma omp parallel for num_threads(threads) schedule(static) if (n > 20000)
  for (int64_t idx = 0; idx < n; ++idx) {
    pk.kind[idx] = classify(pp + 3 * idx, O, inv_res, R, &pk.packed[idx]);
  }
  return collect_ends(pk, optional_labels(labels, n), optional_conf(conf, n), num_classes, O, R, shared_start, threads);
}

namespace {

// Claim, in the visit bitmap, every voxel of the free segment of one end voxel (see apply_frame): the
// walk of segment_keys(); the block id is looked up only when the walk enters another block (allocating
// it on first touch), voxels outside the clip box are skipped. Atomic: claims may race with other threads.
template <bool Atomic>
inline void carve_ray(const Grid& g, Allocator& A, uint64_t* vis, const double* O, const int64_t* key, bool hit,
                      double range_vox, double start) {
  double E[3], S[3];
  ray_end(O, key, hit, range_vox, E);
  for (int a = 0; a < 3; ++a) S[a] = start > 0.0 ? O[a] + (E[a] - O[a]) * start : O[a];
  // segment_keys(S, E) written out, every quantity in a local: stores to the bitmap cannot alias them
  int64_t cx = int64_t(std::floor(S[0])), cy = int64_t(std::floor(S[1])), cz = int64_t(std::floor(S[2]));
  const int64_t ex = int64_t(std::floor(E[0])), ey = int64_t(std::floor(E[1])), ez = int64_t(std::floor(E[2]));
  if (cx == ex && cy == ey && cz == ez) return;
  double dx = E[0] - S[0], dy = E[1] - S[1], dz = E[2] - S[2];
  const double len = std::sqrt((dx * dx + dy * dy) + dz * dz);
  dx = dx / len, dy = dy / len, dz = dz / len;
  const int64_t sx = dx > 0.0 ? 1 : (dx < 0.0 ? -1 : 0);
  const int64_t sy = dy > 0.0 ? 1 : (dy < 0.0 ? -1 : 0);
  const int64_t sz = dz > 0.0 ? 1 : (dz < 0.0 ? -1 : 0);
  double tx = BIG, ty = BIG, tz = BIG, ux = BIG, uy = BIG, uz = BIG;
  if (sx != 0) tx = ((double(cx) + (sx > 0 ? 1.0 : 0.0)) - S[0]) / dx, ux = 1.0 / std::fabs(dx);
  if (sy != 0) ty = ((double(cy) + (sy > 0 ? 1.0 : 0.0)) - S[1]) / dy, uy = 1.0 / std::fabs(dy);
  if (sz != 0) tz = ((double(cz) + (sz > 0 ? 1.0 : 0.0)) - S[2]) / dz, uz = 1.0 / std::fabs(dz);
  const int shift = g.shift, vshift = 3 * g.shift;
  const int64_t mask = g.mask, d1 = g.dims[1], d2 = g.dims[2];
  const int64_t lx = g.lo[0], ly = g.lo[1], lz = g.lo[2], hx = g.hi[0], hy = g.hi[1], hz = g.hi[2];
  const int64_t gx = g.origin[0], gy = g.origin[1], gz = g.origin[2];
  const int32_t* const block_index = g.block_index;
  int64_t bx = std::numeric_limits<int64_t>::min(), by = 0, bz = 0, base = -1;
  const int64_t cap = int64_t(3.0 * len) + 8;
  for (int64_t n = 0;; ++n) {
    // visit (cx, cy, cz)
    if (cx >= lx && cx < hx && cy >= ly && cy < hy && cz >= lz && cz < hz) {
      if ((cx >> shift) != bx || (cy >> shift) != by || (cz >> shift) != bz) {
        bx = cx >> shift, by = cy >> shift, bz = cz >> shift;
        const int64_t c = ((bx - gx) * d1 + (by - gy)) * d2 + (bz - gz);
        int32_t b = __atomic_load_n(block_index + c, __ATOMIC_ACQUIRE);
        if (b < 0) b = A.allocate(g, c);
        base = b < 0 ? -1 : int64_t(b) << vshift;
      }
      if (base >= 0) {
        const int64_t idx = base + ((((cx & mask) << shift) + (cy & mask)) << shift) + (cz & mask);
        uint64_t* word = vis + (idx >> 6);
        const uint64_t bit = uint64_t(1) << (idx & 63);
        // most voxels are claimed already (rays crowd near the camera): test first, write rarely
        if (!(__atomic_load_n(word, __ATOMIC_RELAXED) & bit)) {
          if (Atomic) {
            __atomic_fetch_or(word, bit, __ATOMIC_RELAXED);
          } else {
            *word |= bit;
          }
        }
      }
    }
    if (n >= cap) break;
    const bool a01 = tx < ty, a02 = tx < tz, a12 = ty < tz;
    const bool mx = a01 && a02, my = !a01 && a12, mz = !mx && !my;
    cx += mx ? sx : 0, cy += my ? sy : 0, cz += mz ? sz : 0;
    tx += mx ? ux : 0.0, ty += my ? uy : 0.0, tz += mz ? uz : 0.0;
    if (cx == ex && cy == ey && cz == ez) break;
    const double tmin = tx < ty ? (tx < tz ? tx : tz) : (ty < tz ? ty : tz);
    if (tmin > len) break;
  }
}

}  // namespace

// Apply one frame: hits first (class = argmax of votes, or unlabelled), then free space along every ray
// (ray_end(); range_vox is max_range in voxels; a ray is walked from the fraction starts[s] of its length),
// each voxel at most once. A visit bitmap (one bit per voxel,
// cleared by the caller before a frame) records the voxels updated in this frame; it stays small enough to
// live in cache, so the many repeated visits near the camera do not touch the voxels themselves. A second
// call with the same bitmap after an overflow completes the frame without counting anything twice.
// Blocks are allocated on first touch; alloc: int64 [2] = (blocks in use, capacity), updated in place.
// params: psi, phi, l_min, l_max, unlabelled increment, prior. Returns int64 [4]: voxels hit, voxels
// freed, hit points clipped, 1 if the pool ran out of capacity (call again after growing it).
torch::Tensor apply_frame(torch::Tensor origin_vox, torch::Tensor keys, torch::Tensor votes, torch::Tensor hits,
                          torch::Tensor starts, double range_vox, torch::Tensor block_index, torch::Tensor meta, torch::Tensor block_coords,
                          torch::Tensor alloc, torch::Tensor pool, torch::Tensor visits, torch::Tensor params,
                          int64_t frame, bool labelled, int64_t threads) {
  const Grid g = make_grid(block_index, meta);
  const Pool P = make_pool(pool);
  TORCH_CHECK(block_coords.scalar_type() == torch::kInt64 && block_coords.is_contiguous(), "block_coords: int64");
  TORCH_CHECK(alloc.numel() == 2 && alloc.scalar_type() == torch::kInt64, "alloc must be int64 [2]");
  const int64_t C = votes.size(1);
  const double* O = origin_vox.data_ptr<double>();
  const int64_t* kd = keys.data_ptr<int64_t>();
  TORCH_CHECK(votes.scalar_type() == torch::kInt64, "votes must be int64 (fixed point)");
  const int64_t* vd = votes.data_ptr<int64_t>();
  const int32_t* hd = hits.data_ptr<int32_t>();
  TORCH_CHECK(starts.scalar_type() == torch::kFloat64 && starts.numel() == keys.size(0), "starts: float64 [M]");
  const double* sd = starts.data_ptr<double>();
  TORCH_CHECK(P.C == C, "pool and votes disagree on the number of classes");
  const float* pr = params.data_ptr<float>();
  const float psi = pr[0], phi = pr[1], lmin = pr[2], lmax = pr[3], unl = pr[4];
  int64_t* al = alloc.data_ptr<int64_t>();
  const int64_t B3 = int64_t(1) << (3 * g.shift);
  TORCH_CHECK(visits.scalar_type() == torch::kInt64 && visits.is_contiguous(), "visits must be int64 words");
  TORCH_CHECK(B3 >= 64, "block size must be at least 4");
  uint64_t* vis = reinterpret_cast<uint64_t*>(visits.data_ptr<int64_t>());
  Allocator A{g.block_index, block_coords.data_ptr<int64_t>(), vis, P, al[0], std::min(al[1], block_coords.size(0)),
              B3, pr[5]};
  TORCH_CHECK(A.capacity * B3 <= pool.size(0) && A.capacity * B3 / 64 <= visits.numel(), "pool below capacity");
  const int32_t fr = int32_t(frame);
  const int64_t m = keys.size(0);
  int64_t n_hit = 0, n_free = 0, clipped = 0;
#pragma omp parallel for num_threads(threads) schedule(dynamic, 64) reduction(+ : n_hit, clipped) if (m > 65536)
  for (int64_t s = 0; s < m; ++s) {
    if (hd[s] <= 0) continue;
    const int64_t* key = kd + 3 * s;
    if (g.cell(key[0], key[1], key[2]) < 0) {
      clipped += hd[s];
      continue;
    }
    const int64_t idx = A.index(g, key[0], key[1], key[2]);
    if (idx < 0 || !claim(vis, idx)) continue;
    int64_t best = -1;
    if (labelled) {
      int64_t top = 0;
      for (int64_t c = 0; c < C; ++c)
        if (vd[s * C + c] > top) {
          top = vd[s * C + c];
          best = c;
        }
    }
    float* hv = P.h(idx);
    for (int64_t c = 0; c < C; ++c) {
      const float inc = best < 0 ? unl : (c == best ? psi : phi);
      hv[c] = std::min(std::max(hv[c] + inc, lmin), lmax);
    }
    *P.stamp(idx) = fr;
    ++n_hit;
  }
  // Free space in two passes. The walks only claim voxels in the visit bitmap (which stays in cache), so
  // the many repeated visits near the camera touch neither the pool nor each other's cache lines; then one
  // pass in pool order updates every claimed voxel not yet stamped with this frame (the hits are).
  if (threads <= 1 || m <= 256) {
    for (int64_t s = 0; s < m; ++s) carve_ray<false>(g, A, vis, O, kd + 3 * s, hd[s] > 0, range_vox, sd[s]);
  } else {
#pragma omp parallel for num_threads(threads) schedule(dynamic, 16)
    for (int64_t s = 0; s < m; ++s) carve_ray<true>(g, A, vis, O, kd + 3 * s, hd[s] > 0, range_vox, sd[s]);
  }
  const int64_t words = A.count * (B3 / 64);
#pragma omp parallel for num_threads(threads) schedule(static) reduction(+ : n_free) if (words > (int64_t(1) << 16))
  for (int64_t w = 0; w < words; ++w) {
    for (uint64_t bits = vis[w]; bits != 0; bits &= bits - 1) {
      const int64_t idx = w * 64 + __builtin_ctzll(bits);
      float* hv = P.h(idx);
      int32_t* st = P.stamp(idx);
      if (*st == fr) continue;  // a hit of this frame, or freed by an earlier call for this frame
      *st = fr;
      for (int64_t k = 0; k < C; ++k) hv[k] = std::min(std::max(hv[k] + phi, lmin), lmax);
      ++n_free;
    }
  }
  al[0] = A.count;
  auto out = torch::empty({4}, torch::kInt64);
  int64_t* od = out.data_ptr<int64_t>();
  od[0] = n_hit;
  od[1] = n_free;
  od[2] = clipped;
  od[3] = A.overflow ? 1 : 0;
  return out;
}

namespace {

inline float occupancy_of(const float* hv, int64_t C) {
  float top = hv[0];
  for (int64_t c = 1; c < C; ++c) top = std::max(top, hv[c]);
  float sum = 0.0f;
  for (int64_t c = 0; c < C; ++c) sum += std::exp(hv[c] - top);
  return top + std::log(sum);
}

}  // namespace

// One voxel crossed by a ray, as the walk found it.
struct Crossing {
  int64_t key[3];
  int64_t idx;  // pool index, -1 when unknown
  float L;      // occupancy log-odds (0 when unknown)
};

// Cast rays (origins, unit directions and ranges in voxel units) in one pass: each thread walks a
// contiguous range of rays into its own buffer, then writes its part of the outputs. params: resolution
// (m), occupancy threshold (log-odds), prior class log-odds. Returns offsets [R+1] int64, centres [V, 3]
// float64 (m), state [V] int8 (-1 unknown, 0 free, 1 occupied), p_occ [V] float64 (0.5 unknown) and the
// class distribution [V, 1 + C] float64 (free first; the prior's for unknown voxels).
std::vector<torch::Tensor> cast_rays(torch::Tensor origins, torch::Tensor dirs, torch::Tensor tmax,
                                     torch::Tensor block_index, torch::Tensor meta, torch::Tensor pool,
                                     double resolution, double threshold, double prior, int64_t threads) {
  const Grid g = make_grid(block_index, meta);
  const Pool P = make_pool(pool);
  const int64_t R = origins.size(0), C = P.C, K = C + 1;
  const double* O = origins.data_ptr<double>();
  const double* D = dirs.data_ptr<double>();
  const double* T = tmax.data_ptr<double>();
  const float thr = float(threshold);
  // the prior's distribution, for unknown voxels
  std::vector<double> prior_probs(K);
  {
    double z = 1.0;
    for (int64_t c = 0; c < C; ++c) z += std::exp(prior);
    prior_probs[0] = 1.0 / z;
    for (int64_t c = 0; c < C; ++c) prior_probs[1 + c] = std::exp(prior) / z;
  }
  // each ray up to its first occupied voxel (a voxel never stamped is unknown)
  auto walk = [&](int64_t r, std::vector<Crossing>& buf) {
    ray_runs::walk_voxels(O + 3 * r, D + 3 * r, T[r], [&](int64_t x, int64_t y, int64_t z) {
      const int64_t idx = g.index(x, y, z);
      const bool known = idx >= 0 && *P.stamp(idx) > 0;
      const float L = known ? occupancy_of(P.h(idx), P.C) : 0.0f;
      buf.push_back(Crossing{{x, y, z}, known ? idx : int64_t(-1), L});
      return known && L >= thr;
    });
  };
  auto fill = [&](const Crossing& x, int8_t& state, double& p_occ, double* q) {
    if (x.idx < 0) {
      state = -1;
      p_occ = 0.5;
      for (int64_t k = 0; k < K; ++k) q[k] = prior_probs[k];
      return;
    }
    state = x.L >= thr ? 1 : 0;
    const float* hv = P.h(x.idx);
    double top = 0.0;
    for (int64_t c = 0; c < C; ++c) top = std::max(top, double(hv[c]));
    double z = std::exp(-top);
    q[0] = z;
    for (int64_t c = 0; c < C; ++c) {
      q[1 + c] = std::exp(double(hv[c]) - top);
      z += q[1 + c];
    }
    for (int64_t k = 0; k < K; ++k) q[k] /= z;
    p_occ = 1.0 - q[0];
  };
  return ray_runs::cast_runs<Crossing>(R, K, resolution, threads, walk, fill);
}

// UNKNOWN / FREE / OCCUPIED (-1 / 0 / 1) of pool voxels: those listed in idx (int64, -1: unknown), or the
// first n when idx is empty. A voxel never stamped is unknown.
torch::Tensor voxel_states(torch::Tensor pool, torch::Tensor idx, int64_t n, double threshold, int64_t threads) {
  const Pool P = make_pool(pool);
  const bool listed = idx.numel() > 0;
  const int64_t* id = listed ? idx.data_ptr<int64_t>() : nullptr;
  if (listed) n = idx.numel();
  TORCH_CHECK(listed || (n >= 0 && n <= pool.size(0)), "n exceeds the pool");
  auto out = torch::empty({n}, torch::kInt8);
  int8_t* od = out.data_ptr<int8_t>();
  const float thr = float(threshold);
  const int64_t size = pool.size(0);
#pragma omp parallel for num_threads(threads) schedule(static) if (n > 65536)
  for (int64_t i = 0; i < n; ++i) {
    const int64_t v = listed ? id[i] : i;
    if (v < 0 || v >= size || *P.stamp(v) <= 0) {
      od[i] = -1;
      continue;
    }
    od[i] = occupancy_of(P.h(v), P.C) >= thr ? int8_t(1) : int8_t(0);
  }
  return out;
}

// Frontier voxels of a dense state volume [X, Y, Z] (int8, -1 / 0 / 1; outside counts as unknown): free
// voxels with an occupied and an unknown voxel among their 26 neighbours. Separable 3x3x3 dilations of the
// occupied (bit 0) and unknown (bit 1) masks: along z within rows, then along y and x on whole rows.
torch::Tensor frontier_mask(torch::Tensor states, int64_t threads) {
  TORCH_CHECK(states.dim() == 3 && states.scalar_type() == torch::kInt8 && states.is_contiguous(),
              "states must be contiguous int8 [X, Y, Z]");
  const int64_t X = states.size(0), Y = states.size(1), Z = states.size(2);
  const int8_t* s = states.data_ptr<int8_t>();
  std::vector<uint8_t> a(X * Y * Z), b(X * Y * Z);
  const uint8_t OUT = 2;  // outside the volume: unknown
#pragma omp parallel for num_threads(threads) schedule(static) if (X * Y * Z > (int64_t(1) << 22))
  for (int64_t x = 0; x < X; ++x) {
    for (int64_t y = 0; y < Y; ++y) {
      const int8_t* row = s + (x * Y + y) * Z;
      uint8_t* out = b.data() + (x * Y + y) * Z;
      for (int64_t z = 0; z < Z; ++z) {
        auto m = [&](int64_t k) -> uint8_t {
          return k < 0 || k >= Z ? OUT : uint8_t((row[k] == 1 ? 1 : 0) | (row[k] == -1 ? 2 : 0));
        };
        out[z] = uint8_t(m(z - 1) | m(z) | m(z + 1));
      }
    }
  }
#pragma omp parallel for num_threads(threads) schedule(static) if (X * Y * Z > (int64_t(1) << 22))
  for (int64_t x = 0; x < X; ++x) {
    for (int64_t y = 0; y < Y; ++y) {
      const uint8_t* c = b.data() + (x * Y + y) * Z;
      const uint8_t* lo = y > 0 ? c - Z : nullptr;
      const uint8_t* hi = y + 1 < Y ? c + Z : nullptr;
      uint8_t* out = a.data() + (x * Y + y) * Z;
      for (int64_t z = 0; z < Z; ++z) out[z] = uint8_t(c[z] | (lo ? lo[z] : OUT) | (hi ? hi[z] : OUT));
    }
  }
  auto result = torch::empty({X, Y, Z}, torch::kBool);
  bool* od = result.data_ptr<bool>();
  const int64_t plane = Y * Z;
#pragma omp parallel for num_threads(threads) schedule(static) if (X * Y * Z > (int64_t(1) << 22))
  for (int64_t x = 0; x < X; ++x) {
    const uint8_t* c = a.data() + x * plane;
    const uint8_t* lo = x > 0 ? c - plane : nullptr;
    const uint8_t* hi = x + 1 < X ? c + plane : nullptr;
    const int8_t* st = s + x * plane;
    for (int64_t i = 0; i < plane; ++i) {
      const uint8_t v = uint8_t(c[i] | (lo ? lo[i] : OUT) | (hi ? hi[i] : OUT));
      od[x * plane + i] = st[i] == 0 && v == 3;
    }
  }
  return result;
}

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC pop_options
#endif

// The kernels release the GIL: the map may integrate in one thread while another optimises splats.
PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  using release = pybind11::call_guard<pybind11::gil_scoped_release>;
  m.def("frame_ends_depth", &frame_ends_depth, "End voxels of a depth image", release());
  m.def("frame_ends_points", &frame_ends_points, "End voxels of a world point cloud", release());
  m.def("apply_frame", &apply_frame, "Apply a frame's hits and free space", release());
  m.def("cast_rays", &cast_rays, "Cast rays through the map", release());
  m.def("voxel_states", &voxel_states, "States of the pool's voxels", release());
  m.def("frontier_mask", &frontier_mask, "Frontier voxels of a dense state volume", release());
}
