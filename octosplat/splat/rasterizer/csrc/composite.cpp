// Front-to-back alpha compositing of screen-space Gaussians and its analytic backward (CPU, OpenMP).
//
// Visible Gaussians are depth-sorted once (LSD radix sort on the float bits of camera z, stable,
// so ties keep index order) and binned into bands of image rows. One thread owns one band at a
// time and splats its Gaussians in depth order, each over the pixels of its screen box, into the
// band's per-pixel state (transmittance, channel sums, last contributor). Pixels stop at
// T <= 1e-4 and bands stop when all their pixels have. No per-pixel list is stored: the backward
// replays the same traversal front to back with the running transmittance, using the final
// image to get the colour behind each pair, and writes each (Gaussian, band) gradient to its own
// slot, so no atomics and no per-thread copies of the gradients are needed.
#include <omp.h>

#include <algorithm>
#include <numeric>

#include "rasterizer.h"

namespace octosplat_raster {

namespace {

// Screen-space Gaussian in depth order (rank), packed for the band loops.
struct Splat {
  float mx, my, a, b, c, o;
  int32_t x0, x1, y0, y1;  // inclusive pixel box, clipped to the image
};
constexpr int64_t kSplatWords = 10;  // a Splat as int32 words, to keep it in a tensor for the backward
static_assert(sizeof(Splat) == kSplatWords * sizeof(int32_t), "Splat must pack into 10 words");

// Sorts idx (int32 ids) by keys[id] ascending; keys are positive floats. Stable.
void radix_sort_by_key(const float* keys, std::vector<int32_t>& idx) {
  const size_t n = idx.size();
  std::vector<uint32_t> k(n), k2(n);
  std::vector<int32_t> idx2(n);
  for (size_t i = 0; i < n; ++i) std::memcpy(&k[i], &keys[idx[i]], sizeof(uint32_t));
  for (int shift = 0; shift < 32; shift += 8) {
    size_t count[257] = {0};
    for (size_t i = 0; i < n; ++i) ++count[((k[i] >> shift) & 0xFF) + 1];
    bool trivial = false;
    for (int d = 1; d <= 256; ++d) trivial = trivial || count[d] == n;
    if (trivial) continue;
    for (int d = 0; d < 256; ++d) count[d + 1] += count[d];
    for (size_t i = 0; i < n; ++i) {
      const size_t dst = count[(k[i] >> shift) & 0xFF]++;
      k2[dst] = k[i];
      idx2[dst] = idx[i];
    }
    k.swap(k2);
    idx.swap(idx2);
  }
}

// The pixel box of a Gaussian: pixels whose centre lies within its radii of the projected centre,
// clipped to the image in float before the conversion (empty when x0 > x1 or y0 > y1).
inline void pixel_box(float mx, float my, int32_t rx, int32_t ry, int64_t width, int64_t height, Splat& s) {
  auto lo = [](float v, int64_t size) {
    return static_cast<int32_t>(std::min(std::max(std::ceil(v), 0.0f), static_cast<float>(size)));
  };
  auto hi = [](float v, int64_t size) {
    return static_cast<int32_t>(std::max(std::min(std::floor(v), static_cast<float>(size - 1)), -1.0f));
  };
  s.x0 = lo(mx - rx - 0.5f, width);
  s.x1 = hi(mx + rx - 0.5f, width);
  s.y0 = lo(my - ry - 0.5f, height);
  s.y1 = hi(my + ry - 0.5f, height);
}

// Gathers the per-rank arrays: splats with their boxes, and channels (features, then depth).
void gather_splats(const int32_t* order, int64_t v, const float* m2, const float* con, const float* dep,
                   const float* op, const float* feat, int64_t d, const int32_t* rad, int64_t W, int64_t H,
                   Splat* sp, float* ch) {
  constexpr int64_t kAhead = 16;  // the reads are scattered (depth order): prefetch ahead
#pragma omp parallel for schedule(static) if (v >= kParallelMin)
  for (int64_t s = 0; s < v; ++s) {
#if defined(__GNUC__)
    if (s + kAhead < v) {
      const int64_t ia = order[s + kAhead];
      __builtin_prefetch(m2 + 2 * ia);
      __builtin_prefetch(con + 3 * ia);
      __builtin_prefetch(op + ia);
      __builtin_prefetch(dep + ia);
      __builtin_prefetch(rad + 2 * ia);
      if (d > 0) __builtin_prefetch(feat + ia * d);
    }
#endif
    const int64_t i = order[s];
    Splat& g = sp[s];
    g.mx = m2[2 * i], g.my = m2[2 * i + 1];
    g.a = con[3 * i], g.b = con[3 * i + 1], g.c = con[3 * i + 2];
    g.o = op[i];
    pixel_box(g.mx, g.my, rad[2 * i], rad[2 * i + 1], W, H, g);
    for (int64_t c = 0; c < d; ++c) ch[s * (d + 1) + c] = feat[i * d + c];
    ch[s * (d + 1) + d] = dep[i];
  }
}

// Bands [b0, b1] a splat's box covers; empty (b1 < b0) when the box holds no pixel centre.
inline void splat_bands(const Splat& g, int64_t BH, int32_t& b0, int32_t& b1) {
  b0 = g.y0 / BH;
  b1 = (g.x0 > g.x1 || g.y0 > g.y1) ? b0 - 1 : g.y1 / BH;
}

// Per-thread state of one band (row stride W + kLanes, so an eight-lane chunk that starts on a
// pixel of the image never leaves the buffer).
struct BandState {
  std::vector<float> T, acc, total, gaT, g;
  std::vector<v8f> vf;
  std::vector<int32_t> last;
  void resize(int64_t nc, int64_t npix) {
    if (static_cast<int64_t>(T.size()) < npix) {
      T.resize(npix), total.resize(npix), gaT.resize(npix), last.resize(npix);
    }
    if (static_cast<int64_t>(acc.size()) < nc * npix) acc.resize(nc * npix), g.resize(nc * npix);
    if (static_cast<int64_t>(vf.size()) < nc) vf.resize(nc);
  }
};

const v8f kLaneOffsets = {0.f, 1.f, 2.f, 3.f, 4.f, 5.f, 6.f, 7.f};
const v8i kLaneIds = {0, 1, 2, 3, 4, 5, 6, 7};

// One chunk of a box row: sigma = 0.5 d^T conic d (d = centre - pixel centre) and the alpha
// and Gaussian value exp(-sigma). Forward and backward both call this, so the replay sees
// bit-identical alphas and makes the same skip decisions.
struct Chunk {
  v8f dx, sigma, G, alpha;
};
static inline Chunk eval_chunk(const Splat& g, float dx0, float dy, const Constants& k) {
  Chunk c;
  c.dx = dx0 - kLaneOffsets;
  c.sigma = 0.5f * (g.a * c.dx * c.dx + g.c * dy * dy) + g.b * c.dx * dy;
  c.G = exp8(-c.sigma);
  const v8f oG = g.o * c.G;
  const v8f amax = splat8(k.max_alpha);
  c.alpha = oG < amax ? oG : amax;
  return c;
}

// Composites the band's Gaussians (depth order) into st.T (negated once a pixel is done),
// st.acc (nc planes of channel sums) and st.last (rank of the last contributing Gaussian).
void forward_band(const Splat* sp, const float* ch, int64_t nc, const int32_t* band_start,
                  const int32_t* band_items, int64_t band, int64_t W, int64_t H, int64_t BH,
                  const Constants& k, BandState& st) {
  const int32_t by0 = static_cast<int32_t>(band * BH);
  const int32_t by1 = static_cast<int32_t>(std::min(H, (band + 1) * BH)) - 1;
  const int64_t Wp = W + kLanes, npix = (by1 - by0 + 1) * Wp;
  const int64_t npix_live = (by1 - by0 + 1) * W;
  st.resize(nc, npix);
  std::fill(st.T.begin(), st.T.begin() + npix, 1.0f);
  std::fill(st.acc.begin(), st.acc.begin() + nc * npix, 0.0f);
  std::fill(st.last.begin(), st.last.begin() + npix, -1);
  const v8f zero = splat8(0.0f), thr = splat8(k.alpha_threshold), tmin = splat8(k.transmittance_min);
  int64_t done = 0;
  for (int32_t e = band_start[band]; e < band_start[band + 1] && done < npix_live; ++e) {
    const int32_t s = band_items[e];
    const Splat g = sp[s];
    const float* f = ch + s * nc;
    const int32_t ylo = std::max(g.y0, by0), yhi = std::min(g.y1, by1);
    const v8i rank = splat8i(s);
    v8i ndone = splat8i(0);
    for (int32_t y = ylo; y <= yhi; ++y) {
      const float dy = g.my - (static_cast<float>(y) + 0.5f);
      for (int32_t x = g.x0; x <= g.x1; x += kLanes) {
        const int64_t off = (y - by0) * Wp + x;
        float* Tr = st.T.data() + off;
        int32_t* lr = st.last.data() + off;
        const Chunk c = eval_chunk(g, g.mx - (static_cast<float>(x) + 0.5f), dy, k);
        const v8f Tp = load8(Tr);
        const v8i ok = (kLaneIds <= splat8i(g.x1 - x)) & (c.sigma >= zero) & (c.alpha >= thr) & (Tp > zero);
        const v8f nT = Tp * (1.0f - c.alpha);
        const v8i term = ok & (nT <= tmin);
        const v8i con = ok & ~term;
        const v8f w = con ? c.alpha * Tp : zero;
        store8(Tr, term ? -Tp : (con ? nT : Tp));
        store8(lr, con ? rank : load8(lr));
        ndone -= term;  // true lanes are -1
        for (int64_t ci = 0; ci < nc; ++ci) {
          float* ar = st.acc.data() + ci * npix + off;
          store8(ar, load8(ar) + w * f[ci]);
        }
      }
    }
    done += hsum8(ndone);
  }
}

// Replays forward_band front to back and writes each Gaussian's gradient for this band to its
// slot: (means2d x, y, conic a, b, c, opacity, depth, features...).
void backward_band(const Splat* sp, const float* ch, int64_t nc, const int32_t* band_start,
                   const int32_t* band_items, const int32_t* slot_start, int64_t band, int64_t W,
                   int64_t BH, int32_t rows, int32_t max_last, const Constants& k, BandState& st,
                   float* slots) {
  const int32_t by0 = static_cast<int32_t>(band * BH), by1 = by0 + rows - 1;
  const int64_t Wp = W + kLanes, npix = rows * Wp, d = nc - 1, ng = d + 7;
  const v8f zero = splat8(0.0f), one = splat8(1.0f), thr = splat8(k.alpha_threshold);
  const v8f amax = splat8(k.max_alpha);
  v8f* vf = st.vf.data();
  for (int32_t e = band_start[band]; e < band_start[band + 1]; ++e) {
    const int32_t s = band_items[e];
    const Splat g = sp[s];
    float* out = slots + (slot_start[s] + (band - g.y0 / BH)) * ng;
    if (s > max_last) {  // behind every pixel's last contributor: no gradient from this band
      std::fill(out, out + ng, 0.0f);
      continue;
    }
    const float* f = ch + s * nc;
    const int32_t ylo = std::max(g.y0, by0), yhi = std::min(g.y1, by1);
    const v8i rank = splat8i(s);
    v8f vmx = zero, vmy = zero, va = zero, vb = zero, vc = zero, vo = zero;
    std::fill(vf, vf + nc, zero);
    for (int32_t y = ylo; y <= yhi; ++y) {
      const float dy = g.my - (static_cast<float>(y) + 0.5f);
      for (int32_t x = g.x0; x <= g.x1; x += kLanes) {
        const int64_t off = (y - by0) * Wp + x;
        float* Tr = st.T.data() + off;
        float* ar = st.acc.data() + off;
        const Chunk c = eval_chunk(g, g.mx - (static_cast<float>(x) + 0.5f), dy, k);
        const v8i ok = (kLaneIds <= splat8i(g.x1 - x)) & (c.sigma >= zero) & (c.alpha >= thr) & (rank <= load8(st.last.data() + off));
        const v8f Tp = load8(Tr);
        const v8f alpha = ok ? c.alpha : zero;
        const v8f w = alpha * Tp;
        v8f gf = zero;  // sum_c g_c f_c at each pixel
        for (int64_t ci = 0; ci < nc; ++ci) {
          const v8f gr = load8(st.g.data() + ci * npix + off);
          gf += gr * f[ci];
          vf[ci] += w * gr;
        }
        const v8f accn = load8(ar) + w * gf;
        const v8f ra = one / (one - alpha);
        // d(sum_c g_c C_c)/d alpha: own colour minus what lies behind, plus the silhouette term
        const v8f v_alpha = Tp * gf - (load8(st.total.data() + off) - accn) * ra + load8(st.gaT.data() + off) * ra;
        const v8i live = ok & (g.o * c.G <= amax);  // a clamped alpha has no gradient
        const v8f vs = live ? -v_alpha * alpha : zero;
        vo += live ? v_alpha * c.G : zero;
        va += 0.5f * vs * c.dx * c.dx;
        vb += vs * c.dx * dy;
        vc += (0.5f * dy * dy) * vs;
        vmx += vs * (g.a * c.dx + g.b * dy);
        vmy += vs * (g.b * c.dx + g.c * dy);
        store8(Tr, Tp * (one - alpha));
        store8(ar, accn);
      }
    }
    out[0] = hsum8(vmx), out[1] = hsum8(vmy), out[2] = hsum8(va), out[3] = hsum8(vb);
    out[4] = hsum8(vc), out[5] = hsum8(vo), out[6] = hsum8(vf[d]);
    for (int64_t ci = 0; ci < d; ++ci) out[7 + ci] = hsum8(vf[ci]);
  }
}

// Bands in decreasing number of Gaussians, so that dynamic scheduling hands out the longest
// first and the threads finish together (the image does not depend on the order).
std::vector<int32_t> bands_longest_first(const int32_t* band_start, int64_t nb) {
  std::vector<int32_t> order(nb);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [band_start](int32_t x, int32_t y) {
    return band_start[x + 1] - band_start[x] > band_start[y + 1] - band_start[y];
  });
  return order;
}

// Buffers kept per thread between calls (grow only), so that repeated renders do not pay for
// page faults and zero-filling of the packed arrays.
struct Scratch {
  std::vector<float> slots;
  std::vector<int32_t> idx;
};
Scratch& scratch() {
  static thread_local Scratch s;
  return s;
}

}  // namespace

std::vector<at::Tensor> composite_forward(const at::Tensor& means2d, const at::Tensor& conics,
                                             const at::Tensor& depths, const at::Tensor& opacities,
                                             const at::Tensor& features, const at::Tensor& radii,
                                             int64_t width, int64_t height, int64_t band_height,
                                             const std::vector<double>& constants) {
  const Constants k = unpack_constants(constants);
  const int64_t n = means2d.size(0), d = features.size(1), W = width, H = height, BH = band_height;
  const int64_t nb = (H + BH - 1) / BH;
  const float* m2 = means2d.data_ptr<float>();
  const float* dep = depths.data_ptr<float>();
  const int32_t* rad = radii.data_ptr<int32_t>();

  // Visible Gaussians in depth order, packed by rank, binned into bands of rows.
  Scratch& scr = scratch();
  std::vector<int32_t>& idx = scr.idx;
  idx.clear();
  idx.reserve(n);
  for (int64_t i = 0; i < n; ++i)
    if (rad[2 * i] > 0) idx.push_back(static_cast<int32_t>(i));
  radix_sort_by_key(dep, idx);
  const int64_t v = static_cast<int64_t>(idx.size());
  auto iopts = means2d.options().dtype(at::kInt);
  auto order = at::empty({v}, iopts);
  auto band_start = at::zeros({nb + 1}, iopts);
  auto slot_start = at::empty({v + 1}, iopts);  // a prefix sum: entry 0 here, the rest below
  int32_t* po = order.data_ptr<int32_t>();
  int32_t* pbs = band_start.data_ptr<int32_t>();
  int32_t* pss = slot_start.data_ptr<int32_t>();
  pss[0] = 0;
  if (v > 0) std::memcpy(po, idx.data(), v * sizeof(int32_t));
  const int64_t nc = d + 1;
  auto splats = at::empty({v, kSplatWords}, iopts);
  auto channels = at::empty({v, nc}, means2d.options().dtype(at::kFloat));
  Splat* sp = reinterpret_cast<Splat*>(splats.data_ptr<int32_t>());
  float* ch = channels.data_ptr<float>();
  gather_splats(po, v, m2, conics.data_ptr<float>(), dep, opacities.data_ptr<float>(),
                features.data_ptr<float>(), d, rad, W, H, sp, ch);
  for (int64_t s = 0; s < v; ++s) {
    int32_t b0, b1;
    splat_bands(sp[s], BH, b0, b1);
    for (int32_t b = b0; b <= b1; ++b) ++pbs[b + 1];
    pss[s + 1] = pss[s] + std::max(0, b1 - b0 + 1);
  }
  for (int64_t b = 0; b < nb; ++b) pbs[b + 1] += pbs[b];
  auto band_items = at::empty({static_cast<int64_t>(pbs[nb])}, iopts);
  int32_t* pbi = band_items.data_ptr<int32_t>();
  {
    std::vector<int32_t> fill(pbs, pbs + nb);
    for (int64_t s = 0; s < v; ++s) {
      int32_t b0, b1;
      splat_bands(sp[s], BH, b0, b1);
      for (int32_t b = b0; b <= b1; ++b) pbi[fill[b]++] = static_cast<int32_t>(s);
    }
  }

  auto fopts = means2d.options().dtype(at::kFloat);
  auto out_features = at::empty({H, W, d}, fopts);
  auto out_depth = at::empty({H, W}, fopts);
  auto out_alpha = at::empty({H, W}, fopts);
  auto final_T = at::empty({H, W}, fopts);
  auto last_rank = at::empty({H, W}, iopts);
  float* pf = out_features.data_ptr<float>();
  float* pd = out_depth.data_ptr<float>();
  float* pa = out_alpha.data_ptr<float>();
  float* pt = final_T.data_ptr<float>();
  int32_t* pl = last_rank.data_ptr<int32_t>();

  const std::vector<int32_t> band_order = bands_longest_first(pbs, nb);
#pragma omp parallel if (pbs[nb] >= kParallelMin / 4)
  {
    BandState st;
#pragma omp for schedule(dynamic, 1)
    for (int64_t bi = 0; bi < nb; ++bi) {
      const int64_t band = band_order[bi];
      forward_band(sp, ch, nc, pbs, pbi, band, W, H, BH, k, st);
      const int32_t by0 = static_cast<int32_t>(band * BH);
      const int32_t rows = static_cast<int32_t>(std::min(H, (band + 1) * BH)) - by0;
      const int64_t Wp = W + kLanes, npix = rows * Wp;
      for (int32_t r = 0; r < rows; ++r) {
        for (int64_t x = 0; x < W; ++x) {
          const int64_t p = r * Wp + x, q = (by0 + r) * W + x;
          const float Tf = std::fabs(st.T[p]);
          pt[q] = Tf;
          pa[q] = 1.0f - Tf;
          pl[q] = st.last[p];
          pd[q] = st.acc[d * npix + p];
          float* fo = pf + q * d;
          for (int64_t c = 0; c < d; ++c) fo[c] = st.acc[c * npix + p];
        }
      }
    }
  }
  return {out_features, out_depth, out_alpha, final_T, last_rank, order, band_start, band_items, slot_start,
          splats, channels};
}

std::vector<at::Tensor> composite_backward(
    const at::Tensor& order, const at::Tensor& band_start, const at::Tensor& band_items,
    const at::Tensor& slot_start, const at::Tensor& splats, const at::Tensor& channels,
    const at::Tensor& out_features, const at::Tensor& out_depth, const at::Tensor& final_T,
    const at::Tensor& last_rank, const at::Tensor& v_features, const at::Tensor& v_depth,
    const at::Tensor& v_alpha, int64_t num_gaussians, int64_t width, int64_t height, int64_t band_height,
    const std::vector<double>& constants) {
  const Constants k = unpack_constants(constants);
  const int64_t n = num_gaussians, nc = channels.size(1), d = nc - 1, W = width, H = height;
  const int64_t BH = band_height, nb = (H + BH - 1) / BH, v = order.size(0);
  const int64_t ng = d + 7;  // slot layout: mx, my, a, b, c, o, z, features...
  const int32_t* po = order.data_ptr<int32_t>();
  const int32_t* pbs = band_start.data_ptr<int32_t>();
  const int32_t* pbi = band_items.data_ptr<int32_t>();
  const int32_t* pss = slot_start.data_ptr<int32_t>();
  const Splat* sp = reinterpret_cast<const Splat*>(splats.data_ptr<int32_t>());
  const float* ch = channels.data_ptr<float>();
  Scratch& scr = scratch();
  const int64_t nslots = v > 0 ? pss[v] : 0;
  std::vector<float>& slots = scr.slots;  // every slot is written by its band
  if (static_cast<int64_t>(slots.size()) < nslots * ng) slots.resize(nslots * ng);
  const float* pof = out_features.data_ptr<float>();
  const float* pod = out_depth.data_ptr<float>();
  const float* pt = final_T.data_ptr<float>();
  const int32_t* pl = last_rank.data_ptr<int32_t>();
  const float* gvf = v_features.data_ptr<float>();
  const float* gvd = v_depth.data_ptr<float>();
  const float* gva = v_alpha.data_ptr<float>();

  const std::vector<int32_t> band_order = bands_longest_first(pbs, nb);
#pragma omp parallel if (pbs[nb] >= kParallelMin / 4)
  {
    BandState st;
#pragma omp for schedule(dynamic, 1)
    for (int64_t bi = 0; bi < nb; ++bi) {
      const int64_t band = band_order[bi];
      const int32_t by0 = static_cast<int32_t>(band * BH);
      const int32_t rows = static_cast<int32_t>(std::min(H, (band + 1) * BH)) - by0;
      const int64_t Wp = W + kLanes, npix = rows * Wp;
      st.resize(nc, npix);
      // Band state; the padding columns hold zeros (finite) and last rank -1 (no pair).
      std::fill(st.g.begin(), st.g.begin() + nc * npix, 0.0f);
      std::fill(st.total.begin(), st.total.begin() + npix, 0.0f);
      std::fill(st.gaT.begin(), st.gaT.begin() + npix, 0.0f);
      std::fill(st.acc.begin(), st.acc.begin() + npix, 0.0f);
      std::fill(st.T.begin(), st.T.begin() + npix, 1.0f);
      std::fill(st.last.begin(), st.last.begin() + npix, -1);
      int32_t max_last = -1;
      for (int32_t r = 0; r < rows; ++r) {
        for (int64_t x = 0; x < W; ++x) {
          const int64_t p = r * Wp + x, q = (by0 + r) * W + x;
          float tot = gvd[q] * pod[q];
          for (int64_t c = 0; c < d; ++c) {
            st.g[c * npix + p] = gvf[q * d + c];
            tot += gvf[q * d + c] * pof[q * d + c];
          }
          st.g[d * npix + p] = gvd[q];
          st.total[p] = tot;
          st.gaT[p] = gva[q] * pt[q];
          st.last[p] = pl[q];
          max_last = std::max(max_last, pl[q]);
        }
      }
      backward_band(sp, ch, nc, pbs, pbi, pss, band, W, BH, rows, max_last, k, st,
                    slots.data());
    }
  }

  // A visible Gaussian's row is the sum of its slots, from 0 in slot order; the other rows are
  // zero. Each row is written once, so the gradients need no zero fill beforehand.
  auto fopts = channels.options();
  auto v_means2d = at::empty({n, 2}, fopts);
  auto v_conics = at::empty({n, 3}, fopts);
  auto v_depths = at::empty({n}, fopts);
  auto v_opac = at::empty({n}, fopts);
  auto v_feat = at::empty({n, d}, fopts);
  float* gm = v_means2d.data_ptr<float>();
  float* gc = v_conics.data_ptr<float>();
  float* gd = v_depths.data_ptr<float>();
  float* go = v_opac.data_ptr<float>();
  float* gf = v_feat.data_ptr<float>();
  const float* psl = slots.data();
  std::vector<uint8_t> visible(n, 0);
#pragma omp parallel for schedule(static) if (v >= kParallelMin)
  for (int64_t s = 0; s < v; ++s) {
#if defined(__GNUC__)
    if (s + 16 < v) {  // scattered writes (back to index order): prefetch ahead
      const int64_t ia = po[s + 16];
      __builtin_prefetch(gm + 2 * ia, 1);
      __builtin_prefetch(gc + 3 * ia, 1);
      __builtin_prefetch(go + ia, 1);
      __builtin_prefetch(gd + ia, 1);
      if (d > 0) __builtin_prefetch(gf + ia * d, 1);
    }
#endif
    const int64_t i = po[s];
    visible[i] = 1;
    float sum[7] = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f};  // mx, my, a, b, c, o, z
    float* fi = gf + i * d;
    for (int64_t c = 0; c < d; ++c) fi[c] = 0.0f;
    for (int32_t slot = pss[s]; slot < pss[s + 1]; ++slot) {
      const float* src = psl + slot * ng;
      for (int c = 0; c < 7; ++c) sum[c] += src[c];
      for (int64_t c = 0; c < d; ++c) fi[c] += src[7 + c];
    }
    gm[2 * i] = sum[0], gm[2 * i + 1] = sum[1];
    gc[3 * i] = sum[2], gc[3 * i + 1] = sum[3], gc[3 * i + 2] = sum[4];
    go[i] = sum[5];
    gd[i] = sum[6];
  }
#pragma omp parallel for schedule(static) if (n >= kParallelMin)
  for (int64_t i = 0; i < n; ++i) {
    if (visible[i]) continue;
    gm[2 * i] = gm[2 * i + 1] = 0.0f;
    gc[3 * i] = gc[3 * i + 1] = gc[3 * i + 2] = 0.0f;
    go[i] = gd[i] = 0.0f;
    for (int64_t c = 0; c < d; ++c) gf[i * d + c] = 0.0f;
  }
  return {v_means2d, v_conics, v_depths, v_opac, v_feat};
}

}  // namespace octosplat_raster
