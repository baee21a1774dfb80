// Fused SSIM map and its analytic backward on the CPU (OpenMP over image rows).
//
// Images are [H, W, C] float32, contiguous (channels interleaved, the layout renders come in),
// optionally multiplied by a [H, W] pixel mask first. The window is a 1D Gaussian of odd length
// k applied separably with zero padding (the 3DGS definition); along a row of interleaved
// channels that is a 1D blur whose taps are C floats apart. The forward blurs the five moments
// x, y, x^2, y^2, xy and returns the SSIM map plus the blurred moments for the backward, which
// uses that a symmetric, zero-padded blur is self-adjoint:
//   dL/dx = m * (G * a + 2 x (G * b) + y (G * c))
// with a, b, c the upstream gradient times dS/dmu_x, dS/dE[x^2], dS/dE[xy] per pixel.
// Portable C++ (no intrinsics): the inner loops are written so the compiler vectorises them.

#include <torch/extension.h>

#include <cstdint>
#include <vector>

namespace {

struct Shape {
  int64_t H, W, C, row;  // row = W * C floats
};

// dst[i] = sum_t g[t] * src[i + (t - k/2) * C] over one row of n = W * C floats (zero outside).
inline void blur_row(const float* src, float* dst, int64_t n, int64_t C, const float* g, int64_t k) {
  const int64_t half = k / 2;
  for (int64_t i = 0; i < n; ++i) dst[i] = 0.0f;
  for (int64_t t = 0; t < k; ++t) {
    const int64_t shift = (t - half) * C;
    const int64_t lo = shift < 0 ? -shift : 0;
    const int64_t hi = shift > 0 ? n - shift : n;
    const float gt = g[t];
    for (int64_t i = lo; i < hi; ++i) dst[i] += gt * src[i + shift];
  }
}

// out = sum_t g[t] * plane[h + t - k/2] (one output row of a [H, row] plane, zero outside).
inline void blur_col(const float* plane, float* out, const Shape& s, int64_t h, const float* g, int64_t k) {
  const int64_t half = k / 2;
  for (int64_t i = 0; i < s.row; ++i) out[i] = 0.0f;
  for (int64_t t = 0; t < k; ++t) {
    const int64_t hh = h + t - half;
    if (hh < 0 || hh >= s.H) continue;
    const float* src = plane + hh * s.row;
    const float gt = g[t];
    for (int64_t i = 0; i < s.row; ++i) out[i] += gt * src[i];
  }
}

void check(const torch::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor");
  TORCH_CHECK(t.scalar_type() == torch::kFloat32, name, " must be float32");
  TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
}

Shape shape_of(const torch::Tensor& x, const torch::Tensor& y, const torch::Tensor& mask) {
  TORCH_CHECK(x.dim() == 3 && x.sizes() == y.sizes(), "x and y must be [H, W, C] of one shape");
  const Shape s{x.size(0), x.size(1), x.size(2), x.size(1) * x.size(2)};
  if (mask.numel()) {
    check(mask, "mask");
    TORCH_CHECK(mask.dim() == 2 && mask.size(0) == s.H && mask.size(1) == s.W, "mask must be [H, W]");
  }
  return s;
}

// The four factors of SSIM = (A1 A2) / (B1 B2) from the blurred moments of one element.
struct Factors {
  float A1, A2, B1, B2;
};

inline Factors factors(float mx, float my, float xx, float yy, float xy, float C1, float C2) {
  const float vx = xx - mx * mx, vy = yy - my * my, cxy = xy - mx * my;
  return {2.0f * mx * my + C1, 2.0f * cxy + C2, mx * mx + my * my + C1, vx + vy + C2};
}

}  // namespace

// Returns {ssim [H, W, C], moments [5, H, W, C] = blurred x, y, x^2, y^2, xy of the masked images}.
std::vector<torch::Tensor> ssim_forward(const torch::Tensor& x, const torch::Tensor& y, const torch::Tensor& mask,
                                        const torch::Tensor& window, double c1, double c2) {
  check(x, "x");
  check(y, "y");
  check(window, "window");
  const Shape s = shape_of(x, y, mask);
  const int64_t plane = s.H * s.row, k = window.numel();
  const float* px = x.data_ptr<float>();
  const float* py = y.data_ptr<float>();
  const float* pm = mask.numel() ? mask.data_ptr<float>() : nullptr;
  const float* g = window.data_ptr<float>();
  auto rows = torch::empty({5, s.H, s.W, s.C}, x.options());
  auto mom = torch::empty_like(rows);
  auto ssim = torch::empty_like(x);
  float* pr = rows.data_ptr<float>();
  float* pmom = mom.data_ptr<float>();
  float* ps = ssim.data_ptr<float>();
  const float C1 = static_cast<float>(c1), C2 = static_cast<float>(c2);
#pragma omp parallel
  {
    std::vector<float> raw(5 * s.row);
#pragma omp for schedule(static)
    for (int64_t h = 0; h < s.H; ++h) {
      const int64_t base = h * s.row;
      for (int64_t w = 0; w < s.W; ++w) {
        const float m = pm ? pm[h * s.W + w] : 1.0f;
        for (int64_t c = 0; c < s.C; ++c) {
          const int64_t i = w * s.C + c;
          const float a = px[base + i] * m, b = py[base + i] * m;
          raw[i] = a;
          raw[s.row + i] = b;
          raw[2 * s.row + i] = a * a;
          raw[3 * s.row + i] = b * b;
          raw[4 * s.row + i] = a * b;
        }
      }
      for (int64_t q = 0; q < 5; ++q) blur_row(&raw[q * s.row], pr + q * plane + base, s.row, s.C, g, k);
    }
#pragma omp for schedule(static)
    for (int64_t h = 0; h < s.H; ++h) {
      const int64_t base = h * s.row;
      for (int64_t q = 0; q < 5; ++q) blur_col(pr + q * plane, pmom + q * plane + base, s, h, g, k);
      const float* mx = pmom + base;
      const float* my = mx + plane;
      const float* xx = my + plane;
      const float* yy = xx + plane;
      const float* xy = yy + plane;
      float* out = ps + base;
      for (int64_t i = 0; i < s.row; ++i) {
        const Factors f = factors(mx[i], my[i], xx[i], yy[i], xy[i], C1, C2);
        out[i] = (f.A1 * f.A2) / (f.B1 * f.B2);
      }
    }
  }
  return {ssim, mom};
}

// Gradient of sum(grad * ssim) with respect to x (the unmasked input).
torch::Tensor ssim_backward(const torch::Tensor& grad, const torch::Tensor& x, const torch::Tensor& y,
                            const torch::Tensor& mask, const torch::Tensor& mom, const torch::Tensor& window,
                            double c1, double c2) {
  check(grad, "grad");
  check(x, "x");
  check(y, "y");
  check(mom, "moments");
  check(window, "window");
  const Shape s = shape_of(x, y, mask);
  const int64_t plane = s.H * s.row, k = window.numel();
  const float* px = x.data_ptr<float>();
  const float* py = y.data_ptr<float>();
  const float* pm = mask.numel() ? mask.data_ptr<float>() : nullptr;
  const float* pg = grad.data_ptr<float>();
  const float* pmom = mom.data_ptr<float>();
  const float* g = window.data_ptr<float>();
  auto rows = torch::empty({3, s.H, s.W, s.C}, x.options());
  auto out = torch::empty_like(x);
  float* pr = rows.data_ptr<float>();
  float* po = out.data_ptr<float>();
  const float C1 = static_cast<float>(c1), C2 = static_cast<float>(c2);
#pragma omp parallel
  {
    std::vector<float> abc(3 * s.row);
#pragma omp for schedule(static)
    for (int64_t h = 0; h < s.H; ++h) {
      const int64_t base = h * s.row;
      const float* mx = pmom + base;
      const float* my = mx + plane;
      const float* xx = my + plane;
      const float* yy = xx + plane;
      const float* xy = yy + plane;
      const float* gr = pg + base;
      for (int64_t i = 0; i < s.row; ++i) {
        const Factors f = factors(mx[i], my[i], xx[i], yy[i], xy[i], C1, C2);
        const float gs = gr[i] * (f.A1 * f.A2) / (f.B1 * f.B2);
        // S as a function of mu_x, E[x^2], E[xy] (mu_y, E[y^2] fixed).
        abc[i] = gs * (2.0f * my[i] / f.A1 - 2.0f * my[i] / f.A2 - 2.0f * mx[i] / f.B1 + 2.0f * mx[i] / f.B2);
        abc[s.row + i] = -gs / f.B2;
        abc[2 * s.row + i] = 2.0f * gs / f.A2;
      }
      for (int64_t q = 0; q < 3; ++q) blur_row(&abc[q * s.row], pr + q * plane + base, s.row, s.C, g, k);
    }
    std::vector<float> blurred(3 * s.row);
#pragma omp for schedule(static)
    for (int64_t h = 0; h < s.H; ++h) {
      const int64_t base = h * s.row;
      for (int64_t q = 0; q < 3; ++q) blur_col(pr + q * plane, &blurred[q * s.row], s, h, g, k);
      for (int64_t w = 0; w < s.W; ++w) {
        const float m = pm ? pm[h * s.W + w] : 1.0f;
        for (int64_t c = 0; c < s.C; ++c) {
          const int64_t i = w * s.C + c;
          const float a = px[base + i] * m, b = py[base + i] * m;
          po[base + i] = m * (blurred[i] + 2.0f * a * blurred[s.row + i] + b * blurred[2 * s.row + i]);
        }
      }
    }
  }
  return out;
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("ssim_forward", &ssim_forward, "SSIM map and blurred moments of masked [H, W, C] images");
  m.def("ssim_backward", &ssim_backward, "Gradient of sum(grad * SSIM) with respect to the input x");
}
