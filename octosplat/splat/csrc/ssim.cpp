// Fused SSIM map and its analytic backward on the CPU (OpenMP over rows).
//
// Images are [C, H, W] float32, contiguous. The window is a 1D Gaussian of odd length k applied
// separably with zero padding (the 3DGS definition). The forward blurs the five moments
// x, y, x^2, y^2, xy and returns the SSIM map plus the blurred moments for the backward. The
// backward uses that a symmetric, zero-padded blur is self-adjoint:
//   dL/dx = G * a + 2 x (G * b) + y (G * c)
// with a, b, c the upstream gradient times dS/dmu_x, dS/dE[x^2], dS/dE[xy] per pixel.
// Portable C++ (no intrinsics): the inner loops are written so the compiler vectorises them.

#include <torch/extension.h>

#include <cstdint>
#include <vector>

namespace {

// out[r][w] = sum_t g[t] * in[r][w + t - k/2] for R rows of width W (zero outside the row).
void blur_rows(const float* in, float* out, int64_t R, int64_t W, const float* g, int64_t k) {
  const int64_t half = k / 2;
#pragma omp parallel for schedule(static)
  for (int64_t r = 0; r < R; ++r) {
    const float* src = in + r * W;
    float* dst = out + r * W;
    for (int64_t w = 0; w < W; ++w) dst[w] = 0.0f;
    for (int64_t t = 0; t < k; ++t) {
      const int64_t shift = t - half;
      const int64_t lo = shift < 0 ? -shift : 0;
      const int64_t hi = shift > 0 ? W - shift : W;
      const float gt = g[t];
      for (int64_t w = lo; w < hi; ++w) dst[w] += gt * src[w + shift];
    }
  }
}

// out[p][h][w] = sum_t g[t] * in[p][h + t - k/2][w] for P planes of H x W (zero outside).
void blur_cols(const float* in, float* out, int64_t P, int64_t H, int64_t W, const float* g, int64_t k) {
  const int64_t half = k / 2;
#pragma omp parallel for schedule(static)
  for (int64_t ph = 0; ph < P * H; ++ph) {
    const int64_t p = ph / H, h = ph % H;
    float* dst = out + ph * W;
    for (int64_t w = 0; w < W; ++w) dst[w] = 0.0f;
    for (int64_t t = 0; t < k; ++t) {
      const int64_t hh = h + t - half;
      if (hh < 0 || hh >= H) continue;
      const float* src = in + (p * H + hh) * W;
      const float gt = g[t];
      for (int64_t w = 0; w < W; ++w) dst[w] += gt * src[w];
    }
  }
}

void blur(const float* in, float* tmp, float* out, int64_t P, int64_t H, int64_t W, const float* g, int64_t k) {
  blur_rows(in, tmp, P * H, W, g, k);
  blur_cols(tmp, out, P, H, W, g, k);
}

void check(const torch::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor");
  TORCH_CHECK(t.scalar_type() == torch::kFloat32, name, " must be float32");
  TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
}

}  // namespace

// Returns {ssim [C, H, W], moments [5, C, H, W] = blurred x, y, x^2, y^2, xy}.
std::vector<torch::Tensor> ssim_forward(const torch::Tensor& x, const torch::Tensor& y,
                                        const torch::Tensor& window, double c1, double c2) {
  check(x, "x");
  check(y, "y");
  check(window, "window");
  TORCH_CHECK(x.dim() == 3 && x.sizes() == y.sizes(), "x and y must be [C, H, W] of one shape");
  const int64_t C = x.size(0), H = x.size(1), W = x.size(2), n = C * H * W, k = window.numel();
  auto raw = torch::empty({5, C, H, W}, x.options());
  float* pr = raw.data_ptr<float>();
  const float* px = x.data_ptr<float>();
  const float* py = y.data_ptr<float>();
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < n; ++i) {
    const float a = px[i], b = py[i];
    pr[i] = a;
    pr[n + i] = b;
    pr[2 * n + i] = a * a;
    pr[3 * n + i] = b * b;
    pr[4 * n + i] = a * b;
  }
  auto tmp = torch::empty_like(raw);
  auto mom = torch::empty_like(raw);
  blur(pr, tmp.data_ptr<float>(), mom.data_ptr<float>(), 5 * C, H, W, window.data_ptr<float>(), k);
  auto ssim = torch::empty_like(x);
  float* ps = ssim.data_ptr<float>();
  const float* m = mom.data_ptr<float>();
  const float C1 = static_cast<float>(c1), C2 = static_cast<float>(c2);
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < n; ++i) {
    const float mx = m[i], my = m[n + i];
    const float vx = m[2 * n + i] - mx * mx, vy = m[3 * n + i] - my * my, cxy = m[4 * n + i] - mx * my;
    ps[i] = ((2.0f * mx * my + C1) * (2.0f * cxy + C2)) / ((mx * mx + my * my + C1) * (vx + vy + C2));
  }
  return {ssim, mom};
}

// Gradient of sum(grad * ssim) with respect to x.
torch::Tensor ssim_backward(const torch::Tensor& grad, const torch::Tensor& x, const torch::Tensor& y,
                            const torch::Tensor& mom, const torch::Tensor& window, double c1, double c2) {
  check(grad, "grad");
  check(x, "x");
  check(y, "y");
  check(mom, "moments");
  check(window, "window");
  const int64_t C = x.size(0), H = x.size(1), W = x.size(2), n = C * H * W, k = window.numel();
  auto abc = torch::empty({3, C, H, W}, x.options());
  float* pa = abc.data_ptr<float>();
  const float* m = mom.data_ptr<float>();
  const float* pg = grad.data_ptr<float>();
  const float C1 = static_cast<float>(c1), C2 = static_cast<float>(c2);
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < n; ++i) {
    const float mx = m[i], my = m[n + i];
    const float vx = m[2 * n + i] - mx * mx, vy = m[3 * n + i] - my * my, cxy = m[4 * n + i] - mx * my;
    const float A1 = 2.0f * mx * my + C1, A2 = 2.0f * cxy + C2;
    const float B1 = mx * mx + my * my + C1, B2 = vx + vy + C2;
    const float s = (A1 * A2) / (B1 * B2);
    const float g = pg[i] * s;
    // S as a function of mu_x, E[x^2], E[xy] (mu_y, E[y^2] fixed).
    pa[i] = g * (2.0f * my / A1 - 2.0f * my / A2 - 2.0f * mx / B1 + 2.0f * mx / B2);
    pa[n + i] = g * (-1.0f / B2);
    pa[2 * n + i] = g * (2.0f / A2);
  }
  auto tmp = torch::empty_like(abc);
  auto blurred = torch::empty_like(abc);
  blur(pa, tmp.data_ptr<float>(), blurred.data_ptr<float>(), 3 * C, H, W, window.data_ptr<float>(), k);
  auto out = torch::empty_like(x);
  float* po = out.data_ptr<float>();
  const float* b = blurred.data_ptr<float>();
  const float* px = x.data_ptr<float>();
  const float* py = y.data_ptr<float>();
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < n; ++i) po[i] = b[i] + 2.0f * px[i] * b[n + i] + py[i] * b[2 * n + i];
  return out;
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("ssim_forward", &ssim_forward, "SSIM map and blurred moments of [C, H, W] images");
  m.def("ssim_backward", &ssim_backward, "Gradient of sum(grad * SSIM) with respect to x");
}
