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

// The pixel box of a Gaussian: pixels whose centre lies within radius of the projected centre.
inline void pixel_box(float mx, float my, int32_t rx, int32_t ry, int64_t width, int64_t height, Splat& s) {
  s.x0 = std::max<int32_t>(0, static_cast<int32_t>(std::ceil(mx - rx - 0.5f)));
  s.x1 = std::min<int32_t>(width - 1, static_cast<int32_t>(std::floor(mx + rx - 0.5f)));
  s.y0 = std::max<int32_t>(0, static_cast<int32_t>(std::ceil(my - ry - 0.5f)));
  s.y1 = std::min<int32_t>(height - 1, static_cast<int32_t>(std::floor(my + ry - 0.5f)));
}

// Gathers the per-rank arrays: splats (from the boxes) and channels (features, then depth).
void gather_splats(const int32_t* order, int64_t v, const float* m2, const float* con, const float* dep,
                   const float* op, const float* feat, int64_t d, const int32_t* boxes, std::vector<Splat>& sp,
                   std::vector<float>& ch) {
  sp.resize(v);
  ch.resize(v * (d + 1));
#pragma omp parallel for schedule(static)
  for (int64_t s = 0; s < v; ++s) {
    const int64_t i = order[s];
    Splat& g = sp[s];
    g.mx = m2[2 * i], g.my = m2[2 * i + 1];
    g.a = con[3 * i], g.b = con[3 * i + 1], g.c = con[3 * i + 2];
    g.o = op[i];
    g.x0 = boxes[4 * s], g.x1 = boxes[4 * s + 1], g.y0 = boxes[4 * s + 2], g.y1 = boxes[4 * s + 3];
    for (int64_t c = 0; c < d; ++c) ch[s * (d + 1) + c] = feat[i * d + c];
    ch[s * (d + 1) + d] = dep[i];
  }
}

}  // namespace

std::vector<torch::Tensor> composite_forward(const torch::Tensor& means2d, const torch::Tensor& conics,
                                             const torch::Tensor& depths, const torch::Tensor& opacities,
                                             const torch::Tensor& features, const torch::Tensor& radii,
                                             int64_t width, int64_t height, int64_t band_height,
                                             const std::vector<double>& constants) {
  const Constants k = unpack_constants(constants);
  const int64_t n = means2d.size(0), d = features.size(1), W = width, H = height, BH = band_height;
  const int64_t nb = (H + BH - 1) / BH;
  const float* m2 = means2d.data_ptr<float>();
  const float* dep = depths.data_ptr<float>();
  const int32_t* rad = radii.data_ptr<int32_t>();

  // Visible Gaussians whose box holds a pixel centre, in depth order.
  std::vector<int32_t> idx;
  std::vector<Splat> boxes_tmp(n);
  idx.reserve(n);
  for (int64_t i = 0; i < n; ++i) {
    if (rad[2 * i] <= 0) continue;
    pixel_box(m2[2 * i], m2[2 * i + 1], rad[2 * i], rad[2 * i + 1], W, H, boxes_tmp[i]);
    if (boxes_tmp[i].x0 > boxes_tmp[i].x1 || boxes_tmp[i].y0 > boxes_tmp[i].y1) continue;
    idx.push_back(static_cast<int32_t>(i));
  }
  radix_sort_by_key(dep, idx);
  const int64_t v = static_cast<int64_t>(idx.size());
  auto iopts = means2d.options().dtype(torch::kInt32);
  auto order = torch::empty({v}, iopts);
  auto boxes = torch::empty({v, 4}, iopts);
  auto band_start = torch::zeros({nb + 1}, iopts);
  auto slot_start = torch::zeros({v + 1}, iopts);
  int32_t* po = order.data_ptr<int32_t>();
  int32_t* pb = boxes.data_ptr<int32_t>();
  int32_t* pbs = band_start.data_ptr<int32_t>();
  int32_t* pss = slot_start.data_ptr<int32_t>();
  for (int64_t s = 0; s < v; ++s) {
    const Splat& g = boxes_tmp[idx[s]];
    po[s] = idx[s];
    pb[4 * s] = g.x0, pb[4 * s + 1] = g.x1, pb[4 * s + 2] = g.y0, pb[4 * s + 3] = g.y1;
    const int32_t b0 = g.y0 / BH, b1 = g.y1 / BH;
    for (int32_t b = b0; b <= b1; ++b) ++pbs[b + 1];
    pss[s + 1] = pss[s] + (b1 - b0 + 1);
  }
  for (int64_t b = 0; b < nb; ++b) pbs[b + 1] += pbs[b];
  auto band_items = torch::empty({static_cast<int64_t>(pbs[nb])}, iopts);
  int32_t* pbi = band_items.data_ptr<int32_t>();
  {
    std::vector<int32_t> fill(pbs, pbs + nb);
    for (int64_t s = 0; s < v; ++s) {
      for (int32_t b = pb[4 * s + 2] / BH; b <= pb[4 * s + 3] / BH; ++b) pbi[fill[b]++] = static_cast<int32_t>(s);
    }
  }
  std::vector<Splat> sp;
  std::vector<float> ch;
  gather_splats(po, v, m2, conics.data_ptr<float>(), dep, opacities.data_ptr<float>(),
                features.data_ptr<float>(), d, pb, sp, ch);

  auto fopts = means2d.options().dtype(torch::kFloat32);
  auto out_features = torch::empty({H, W, d}, fopts);
  auto out_depth = torch::empty({H, W}, fopts);
  auto out_alpha = torch::empty({H, W}, fopts);
  auto final_T = torch::empty({H, W}, fopts);
  auto last_rank = torch::empty({H, W}, iopts);
  float* pf = out_features.data_ptr<float>();
  float* pd = out_depth.data_ptr<float>();
  float* pa = out_alpha.data_ptr<float>();
  float* pt = final_T.data_ptr<float>();
  int32_t* pl = last_rank.data_ptr<int32_t>();
  const int64_t nc = d + 1;

#pragma omp parallel
  {
    std::vector<float> T(BH * W), acc(nc * BH * W), wbuf(W);
    std::vector<int32_t> last(BH * W);
#pragma omp for schedule(dynamic, 1)
    for (int64_t band = 0; band < nb; ++band) {
      const int32_t by0 = static_cast<int32_t>(band * BH);
      const int32_t by1 = static_cast<int32_t>(std::min(H, (band + 1) * BH)) - 1;
      const int64_t npix = (by1 - by0 + 1) * W;
      std::fill(T.begin(), T.begin() + npix, 1.0f);
      std::fill(acc.begin(), acc.begin() + nc * npix, 0.0f);
      std::fill(last.begin(), last.begin() + npix, -1);
      int64_t done = 0;
      for (int32_t e = pbs[band]; e < pbs[band + 1] && done < npix; ++e) {
        const int32_t s = pbi[e];
        const Splat g = sp[s];
        const float* f = ch.data() + s * nc;
        const int32_t ylo = std::max(g.y0, by0), yhi = std::min(g.y1, by1);
        const int32_t nx = g.x1 - g.x0 + 1;
        for (int32_t y = ylo; y <= yhi; ++y) {
          const int64_t row = (y - by0) * W + g.x0;
          float* Tr = T.data() + row;
          int32_t* lr = last.data() + row;
          float* w = wbuf.data();
          const float dy = g.my - (static_cast<float>(y) + 0.5f);
          const float cdy = 0.5f * g.c * dy * dy;
          int32_t ndone = 0;
#pragma omp simd reduction(+ : ndone)
          for (int32_t j = 0; j < nx; ++j) {
            const float dx = g.mx - (static_cast<float>(g.x0 + j) + 0.5f);
            const float sigma = 0.5f * g.a * dx * dx + cdy + g.b * dx * dy;
            const float alpha = std::min(k.max_alpha, g.o * fast_exp_neg(-sigma));
            const float Tp = Tr[j];
            const bool ok = sigma >= 0.0f && alpha >= k.alpha_threshold && Tp > 0.0f;
            const float nT = Tp * (1.0f - alpha);
            const bool term = ok && nT <= k.transmittance_min;
            const bool con = ok && !term;
            w[j] = con ? alpha * Tp : 0.0f;
            Tr[j] = term ? -Tp : (con ? nT : Tp);
            lr[j] = con ? s : lr[j];
            ndone += term ? 1 : 0;
          }
          done += ndone;
          for (int64_t c = 0; c < nc; ++c) {
            const float fc = f[c];
            float* ar = acc.data() + c * npix + row;
#pragma omp simd
            for (int32_t j = 0; j < nx; ++j) ar[j] += w[j] * fc;
          }
        }
      }
      const int64_t base = by0 * W;
      for (int64_t p = 0; p < npix; ++p) {
        const float Tf = std::fabs(T[p]);
        pt[base + p] = Tf;
        pa[base + p] = 1.0f - Tf;
        pl[base + p] = last[p];
        pd[base + p] = acc[d * npix + p];
        float* fo = pf + (base + p) * d;
        for (int64_t c = 0; c < d; ++c) fo[c] = acc[c * npix + p];
      }
    }
  }
  return {out_features, out_depth, out_alpha, final_T, last_rank, order, band_start, band_items, slot_start, boxes};
}

std::vector<torch::Tensor> composite_backward(
    const torch::Tensor& means2d, const torch::Tensor& conics, const torch::Tensor& depths,
    const torch::Tensor& opacities, const torch::Tensor& features, const torch::Tensor& order,
    const torch::Tensor& band_start, const torch::Tensor& band_items, const torch::Tensor& slot_start,
    const torch::Tensor& boxes, const torch::Tensor& out_features, const torch::Tensor& out_depth,
    const torch::Tensor& final_T, const torch::Tensor& last_rank, const torch::Tensor& v_features,
    const torch::Tensor& v_depth, const torch::Tensor& v_alpha, int64_t width, int64_t height,
    int64_t band_height, const std::vector<double>& constants) {
  const Constants k = unpack_constants(constants);
  const int64_t n = means2d.size(0), d = features.size(1), W = width, H = height, BH = band_height;
  const int64_t nb = (H + BH - 1) / BH, v = order.size(0), nc = d + 1;
  const int64_t ng = d + 7;  // slot layout: mx, my, a, b, c, o, z, features...
  const int32_t* po = order.data_ptr<int32_t>();
  const int32_t* pbs = band_start.data_ptr<int32_t>();
  const int32_t* pbi = band_items.data_ptr<int32_t>();
  const int32_t* pss = slot_start.data_ptr<int32_t>();
  const int32_t* pb = boxes.data_ptr<int32_t>();
  std::vector<Splat> sp;
  std::vector<float> ch;
  gather_splats(po, v, means2d.data_ptr<float>(), conics.data_ptr<float>(), depths.data_ptr<float>(),
                opacities.data_ptr<float>(), features.data_ptr<float>(), d, pb, sp, ch);
  const int64_t nslots = v > 0 ? pss[v] : 0;
  std::vector<float> slots(nslots * ng, 0.0f);
  const float* pof = out_features.data_ptr<float>();
  const float* pod = out_depth.data_ptr<float>();
  const float* pt = final_T.data_ptr<float>();
  const int32_t* pl = last_rank.data_ptr<int32_t>();
  const float* gvf = v_features.data_ptr<float>();
  const float* gvd = v_depth.data_ptr<float>();
  const float* gva = v_alpha.data_ptr<float>();

#pragma omp parallel
  {
    std::vector<float> T(BH * W), acc(BH * W), total(BH * W), gaT(BH * W), g(nc * BH * W);
    std::vector<int32_t> last(BH * W);
    std::vector<float> wbuf(W), abuf(W), ebuf(W), gf(W), vf(nc);
#pragma omp for schedule(dynamic, 1)
    for (int64_t band = 0; band < nb; ++band) {
      const int32_t by0 = static_cast<int32_t>(band * BH);
      const int32_t by1 = static_cast<int32_t>(std::min(H, (band + 1) * BH)) - 1;
      const int64_t npix = (by1 - by0 + 1) * W, base = by0 * W;
      int32_t max_last = -1;
      for (int64_t p = 0; p < npix; ++p) {
        const int64_t q = base + p;
        float tot = gvd[q] * pod[q];
        for (int64_t c = 0; c < d; ++c) {
          g[c * npix + p] = gvf[q * d + c];
          tot += gvf[q * d + c] * pof[q * d + c];
        }
        g[d * npix + p] = gvd[q];
        total[p] = tot;
        gaT[p] = gva[q] * pt[q];
        T[p] = 1.0f;
        acc[p] = 0.0f;
        last[p] = pl[q];
        max_last = std::max(max_last, pl[q]);
      }
      for (int32_t e = pbs[band]; e < pbs[band + 1]; ++e) {
        const int32_t s = pbi[e];
        if (s > max_last) break;
        const Splat gs = sp[s];
        const float* f = ch.data() + s * nc;
        const int32_t ylo = std::max(gs.y0, by0), yhi = std::min(gs.y1, by1);
        const int32_t nx = gs.x1 - gs.x0 + 1;
        float vmx = 0, vmy = 0, va = 0, vb = 0, vc = 0, vo = 0;
        std::fill(vf.begin(), vf.end(), 0.0f);
        for (int32_t y = ylo; y <= yhi; ++y) {
          const int64_t row = (y - by0) * W + gs.x0;
          const float dy = gs.my - (static_cast<float>(y) + 0.5f);
          const float cdy = 0.5f * gs.c * dy * dy;
          const float* Tr = T.data() + row;
          const int32_t* lr = last.data() + row;
          float* w = wbuf.data();
          float* al = abuf.data();
          float* ex = ebuf.data();
          float* gfr = gf.data();
#pragma omp simd
          for (int32_t j = 0; j < nx; ++j) {
            const float dx = gs.mx - (static_cast<float>(gs.x0 + j) + 0.5f);
            const float sigma = 0.5f * gs.a * dx * dx + cdy + gs.b * dx * dy;
            const float G = fast_exp_neg(-sigma);
            const float alpha = std::min(k.max_alpha, gs.o * G);
            const bool ok = sigma >= 0.0f && alpha >= k.alpha_threshold && s <= lr[j];
            w[j] = ok ? alpha * Tr[j] : 0.0f;
            al[j] = ok ? alpha : 0.0f;
            ex[j] = G;
            gfr[j] = 0.0f;
          }
          for (int64_t c = 0; c < nc; ++c) {
            const float fc = f[c];
            const float* gr = g.data() + c * npix + row;
            float sum = 0.0f;
#pragma omp simd reduction(+ : sum)
            for (int32_t j = 0; j < nx; ++j) {
              gfr[j] += gr[j] * fc;
              sum += w[j] * gr[j];
            }
            vf[c] += sum;
          }
          float* Tw = T.data() + row;
          float* aw = acc.data() + row;
          const float* tr = total.data() + row;
          const float* gar = gaT.data() + row;
#pragma omp simd reduction(+ : vmx, vmy, va, vb, vc, vo)
          for (int32_t j = 0; j < nx; ++j) {
            const float alpha = al[j];
            const bool ok = alpha > 0.0f;
            const float Tp = Tw[j];
            const float accn = aw[j] + w[j] * gfr[j];
            const float ra = 1.0f / (1.0f - alpha);
            const float v_alpha = Tp * gfr[j] - (tr[j] - accn) * ra + gar[j] * ra;
            const bool live = ok && gs.o * ex[j] <= k.max_alpha;
            const float vs = live ? -v_alpha * alpha : 0.0f;
            vo += live ? v_alpha * ex[j] : 0.0f;
            const float dx = gs.mx - (static_cast<float>(gs.x0 + j) + 0.5f);
            va += 0.5f * vs * dx * dx;
            vb += vs * dx * dy;
            vc += 0.5f * vs * dy * dy;
            vmx += vs * (gs.a * dx + gs.b * dy);
            vmy += vs * (gs.b * dx + gs.c * dy);
            Tw[j] = ok ? Tp * (1.0f - alpha) : Tp;
            aw[j] = ok ? accn : aw[j];
          }
        }
        float* out = slots.data() + (pss[s] + (band - gs.y0 / BH)) * ng;
        out[0] = vmx, out[1] = vmy, out[2] = va, out[3] = vb, out[4] = vc, out[5] = vo, out[6] = vf[d];
        for (int64_t c = 0; c < d; ++c) out[7 + c] = vf[c];
      }
    }
  }

  auto fopts = means2d.options().dtype(torch::kFloat32);
  auto v_means2d = torch::zeros({n, 2}, fopts);
  auto v_conics = torch::zeros({n, 3}, fopts);
  auto v_depths = torch::zeros({n}, fopts);
  auto v_opac = torch::zeros({n}, fopts);
  auto v_feat = torch::zeros({n, d}, fopts);
  float* gm = v_means2d.data_ptr<float>();
  float* gc = v_conics.data_ptr<float>();
  float* gd = v_depths.data_ptr<float>();
  float* go = v_opac.data_ptr<float>();
  float* gf = v_feat.data_ptr<float>();
#pragma omp parallel
  {
    std::vector<double> sum(ng);
#pragma omp for schedule(static)
    for (int64_t s = 0; s < v; ++s) {
    std::fill(sum.begin(), sum.end(), 0.0);
    for (int32_t slot = pss[s]; slot < pss[s + 1]; ++slot)
      for (int64_t c = 0; c < ng; ++c) sum[c] += slots[slot * ng + c];
    const int64_t i = po[s];
    gm[2 * i] = sum[0], gm[2 * i + 1] = sum[1];
    gc[3 * i] = sum[2], gc[3 * i + 1] = sum[3], gc[3 * i + 2] = sum[4];
    go[i] = sum[5];
    gd[i] = sum[6];
    for (int64_t c = 0; c < d; ++c) gf[i * d + c] = sum[7 + c];
    }
  }
  return {v_means2d, v_conics, v_depths, v_opac, v_feat};
}

}  // namespace octosplat_raster
