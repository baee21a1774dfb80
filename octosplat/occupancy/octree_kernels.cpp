// Compiled read-outs of a live OctoMap tree (pyoctomap's OcTree): voxel look-ups, leaf listing, ray casts.
//
// The kernels read OctoMap 1.10's nodes in place, from the root node's address that pyoctomap hands out
// (OcTree.getRoot()._get_ptr_addr()). A node is OcTreeDataNode<float> of octomap/OcTreeDataNode.h:
// a children array pointer (8 entries, NULL where absent; NULL itself when the node has none), then the
// log-odds. The descent is OctoMap's OcTreeBaseImpl::search: child index bit 0 from x, 1 from y, 2 from
// z, a node without children answers for its whole subtree (pruned), a missing child of a node that has
// children is unknown. Keys here are ours, floor(coordinate / resolution); OctoMap's add 32768. The
// Python twins (octree_access.ReferenceOctree) read the same tree through pyoctomap's own API; the tests
// compare the two. Nothing here writes to the tree.

#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#if defined(__clang__)
#pragma clang fp contract(off)
#elif defined(__GNUC__)
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
#endif

#include "ray_runs.h"

namespace {

constexpr int TREE_DEPTH = 16;
constexpr int64_t TREE_MAX_VAL = 32768;
constexpr int64_t KEY_OFFSET = int64_t(1) << 20;  // the semantic layer's packed keys, as octomap_map._pack
const float UNKNOWN_VALUE = std::numeric_limits<float>::quiet_NaN();

// OctoMap 1.10's OcTreeDataNode<float> (AbstractOcTreeNode is empty and nothing is virtual).
struct Node {
  Node** children;
  float value;
};

const Node* root_of(int64_t address) { return reinterpret_cast<const Node*>(static_cast<uintptr_t>(address)); }

// The node answering for OctoMap key (x, y, z) and how many low key bits it spans: a leaf at the finest
// level spans 0, a pruned leaf i + 1 at level i; a NULL node (unknown) spans the subtree that is missing.
struct Found {
  const Node* node;
  int span;
};

inline Found search(const Node* root, uint32_t x, uint32_t y, uint32_t z) {
  if (root == nullptr) return {nullptr, TREE_DEPTH};
  const Node* cur = root;
  for (int i = TREE_DEPTH - 1; i >= 0; --i) {
    const unsigned pos = ((x >> i) & 1u) | (((y >> i) & 1u) << 1) | (((z >> i) & 1u) << 2);
    Node** ch = cur->children;
    if (ch != nullptr && ch[pos] != nullptr) {
      cur = ch[pos];
      continue;
    }
    bool has_children = false;
    if (ch != nullptr)
      for (int c = 0; c < 8; ++c) has_children = has_children || ch[c] != nullptr;
    if (!has_children) return {cur, i + 1};
    return {nullptr, i};
  }
  return {cur, 0};
}

// Log-odds of our key (NaN: unknown, also outside OctoMap's key range), with a one-entry cache: a key in
// the region the previous answer spans gets the same answer without a descent.
struct Lookup {
  const Node* root;
  int64_t cx = 0, cy = 0, cz = 0;
  int span = -1;
  float value = UNKNOWN_VALUE;

  inline float operator()(int64_t i, int64_t j, int64_t k) {
    const int64_t x = i + TREE_MAX_VAL, y = j + TREE_MAX_VAL, z = k + TREE_MAX_VAL;
    if (x < 0 || y < 0 || z < 0 || x >= 2 * TREE_MAX_VAL || y >= 2 * TREE_MAX_VAL || z >= 2 * TREE_MAX_VAL)
      return UNKNOWN_VALUE;
    if (span >= 0 && (x >> span) == cx && (y >> span) == cy && (z >> span) == cz) return value;
    const Found f = search(root, uint32_t(x), uint32_t(y), uint32_t(z));
    span = f.span;
    cx = x >> span, cy = y >> span, cz = z >> span;
    value = f.node == nullptr ? UNKNOWN_VALUE : f.node->value;
    return value;
  }
};

inline int64_t pack_key(int64_t i, int64_t j, int64_t k) {
  return ((i + KEY_OFFSET) << 42) | ((j + KEY_OFFSET) << 21) | (k + KEY_OFFSET);
}

// Row of packed key p in the sorted semantic keys, or -1.
inline int64_t semantic_row(const int64_t* keys, int64_t n, int64_t p) {
  const int64_t* it = std::lower_bound(keys, keys + n, p);
  return (it != keys + n && *it == p) ? int64_t(it - keys) : -1;
}

int worker_count(int64_t n, int64_t threads) { return n > 4096 ? int(std::max<int64_t>(1, threads)) : 1; }

}  // namespace

// Log-odds [N] float32 of voxel keys [N, 3] int64 (ours), NaN where the tree holds no node.
torch::Tensor lookup(int64_t root, torch::Tensor keys, int64_t threads) {
  TORCH_CHECK(keys.dim() == 2 && keys.size(1) == 3 && keys.scalar_type() == torch::kInt64 && keys.is_contiguous(),
              "keys must be contiguous int64 [N, 3]");
  const int64_t n = keys.size(0);
  const int64_t* K = keys.data_ptr<int64_t>();
  auto out = torch::empty({n}, torch::kFloat32);
  float* v = out.data_ptr<float>();
  const Node* r = root_of(root);
#pragma omp parallel num_threads(worker_count(n, threads))
  {
    Lookup look{r};
#pragma omp for schedule(static)
    for (int64_t q = 0; q < n; ++q) v[q] = look(K[3 * q], K[3 * q + 1], K[3 * q + 2]);
  }
  return out;
}

namespace {

// Depth-first over the tree in OctoMap's leaf-iterator order (child 0 first); a pruned leaf of 2^s
// voxels per edge is expanded x-major, then y, then z.
void collect_leaves(const Node* node, int level, int64_t x, int64_t y, int64_t z, std::vector<int64_t>& keys,
                    std::vector<float>& values) {
  Node** ch = node->children;
  bool has_children = false;
  if (ch != nullptr)
    for (int c = 0; c < 8; ++c) has_children = has_children || ch[c] != nullptr;
  if (!has_children) {
    const int64_t n = int64_t(1) << level;
    for (int64_t a = 0; a < n; ++a)
      for (int64_t b = 0; b < n; ++b)
        for (int64_t c = 0; c < n; ++c) {
          keys.push_back(x + a - TREE_MAX_VAL);
          keys.push_back(y + b - TREE_MAX_VAL);
          keys.push_back(z + c - TREE_MAX_VAL);
          values.push_back(node->value);
        }
    return;
  }
  const int64_t half = int64_t(1) << (level - 1);
  for (int c = 0; c < 8; ++c) {
    if (ch[c] == nullptr) continue;
    collect_leaves(ch[c], level - 1, x + ((c & 1) ? half : 0), y + ((c & 2) ? half : 0), z + ((c & 4) ? half : 0),
                   keys, values);
  }
}

}  // namespace

// Every leaf voxel of the tree, pruned leaves expanded: keys [N, 3] int64 (ours) and log-odds [N] float32.
std::vector<torch::Tensor> leaves(int64_t root) {
  std::vector<int64_t> keys;
  std::vector<float> values;
  const Node* r = root_of(root);
  if (r != nullptr) collect_leaves(r, TREE_DEPTH, 0, 0, 0, keys, values);
  const int64_t n = int64_t(values.size());
  auto k = torch::empty({n, 3}, torch::kInt64);
  auto v = torch::empty({n}, torch::kFloat32);
  std::copy(keys.begin(), keys.end(), k.data_ptr<int64_t>());
  std::copy(values.begin(), values.end(), v.data_ptr<float>());
  return {k, v};
}

namespace {

struct Crossing {
  int64_t key[3];
  float value;  // NaN: unknown
};

}  // namespace

// Cast rays (origins, unit directions and ranges in voxel units) through the tree. threshold: OctoMap's
// occupancy threshold as log-odds (a node is occupied when its float log-odds reaches it). sem_keys [S]
// sorted packed keys and sem_h [S, C] float32 class log-odds: the semantic layer. Returns offsets [R+1]
// int64, centres [V, 3] float64 (m), state [V] int8 (-1 unknown, 0 free, 1 occupied), p_occ [V] float64
// (OctoMap's probability of the node's log-odds; 0.5 unknown) and [V, 1 + C] float64
// [1 - p_occ, p_occ * softmax(h)] (uniform classes where the voxel has no semantic entry).
std::vector<torch::Tensor> cast_rays(int64_t root, torch::Tensor origins, torch::Tensor dirs, torch::Tensor tmax,
                                     double threshold, torch::Tensor sem_keys, torch::Tensor sem_h,
                                     double resolution, int64_t threads) {
  TORCH_CHECK(sem_h.dim() == 2 && sem_h.scalar_type() == torch::kFloat32 && sem_h.is_contiguous(),
              "sem_h must be contiguous float32 [S, C]");
  TORCH_CHECK(sem_keys.scalar_type() == torch::kInt64 && sem_keys.numel() == sem_h.size(0),
              "sem_keys must be int64 [S] beside sem_h");
  const int64_t R = origins.size(0), C = sem_h.size(1), K = C + 1, S = sem_keys.numel();
  const double* O = origins.data_ptr<double>();
  const double* D = dirs.data_ptr<double>();
  const double* T = tmax.data_ptr<double>();
  const int64_t* SK = sem_keys.data_ptr<int64_t>();
  const float* SH = sem_h.data_ptr<float>();
  const float thr = float(threshold);
  // each ray up to its first occupied voxel (a NaN, unknown, is never occupied)
  auto walk = [look = Lookup{root_of(root)}, thr, O, D, T](int64_t q, std::vector<Crossing>& buf) mutable {
    ray_runs::walk_voxels(O + 3 * q, D + 3 * q, T[q], [&](int64_t x, int64_t y, int64_t z) {
      const float v = look(x, y, z);
      buf.push_back(Crossing{{x, y, z}, v});
      return v >= thr;
    });
  };
  auto fill = [&](const Crossing& x, int8_t& state, double& p_occ, double* out) {
    const bool known = !std::isnan(x.value);
    state = known ? (x.value >= thr ? 1 : 0) : -1;
    const double p = known ? 1.0 - 1.0 / (1.0 + std::exp(double(x.value))) : 0.5;
    p_occ = p;
    out[0] = 1.0 - p;
    const int64_t row = S ? semantic_row(SK, S, pack_key(x.key[0], x.key[1], x.key[2])) : -1;
    if (row < 0) {
      for (int64_t c = 0; c < C; ++c) out[1 + c] = p * (1.0 / double(C));
      return;
    }
    const float* h = SH + C * row;
    double top = double(h[0]);
    for (int64_t c = 1; c < C; ++c) top = std::max(top, double(h[c]));
    double z = 0.0;
    for (int64_t c = 0; c < C; ++c) z += std::exp(double(h[c]) - top);
    for (int64_t c = 0; c < C; ++c) out[1 + c] = p * (std::exp(double(h[c]) - top) / z);
  };
  return ray_runs::cast_runs<Crossing>(R, K, resolution, threads, walk, fill);
}

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC pop_options
#endif

// The kernels release the GIL; the caller holds the map's lock, so the tree does not change meanwhile.
PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  using release = pybind11::call_guard<pybind11::gil_scoped_release>;
  m.def("lookup", &lookup, "Log-odds of voxel keys in an OctoMap tree (NaN: unknown)", release());
  m.def("leaves", &leaves, "Every leaf voxel of an OctoMap tree", release());
  m.def("cast_rays", &cast_rays, "Cast rays through an OctoMap tree", release());
}
