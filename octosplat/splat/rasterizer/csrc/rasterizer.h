// Differentiable Gaussian rasterizer, CPU kernel: shared declarations and small inline helpers.
// Portable C++17 + OpenMP (x86_64 and aarch64); vectorised by the compiler, no intrinsics.
#pragma once

#include <torch/extension.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace octosplat_raster {

// Image-formation constants, passed from Python (octosplat.splat.rasterizer.constants).
struct Constants {
  float eps2d;
  float alpha_threshold;
  float max_alpha;
  float transmittance_min;
  float extent_cap;
  float fov_margin;
};

// exp(x) for x <= 0, float, branch-free so that loops calling it vectorise; relative error
// about 2e-7 (Cephes expf polynomial). Arguments below -87 return about 1e-38.
static inline float fast_exp_neg(float x) {
  x = x < -87.0f ? -87.0f : x;
  // n = round(x / ln 2) with the 1.5 * 2^23 trick (round to nearest, default rounding mode).
  const float magic = 12582912.0f;
  float n = (x * 1.44269504088896341f + magic) - magic;
  float r = x - n * 0.693359375f;
  r = r + n * 2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  float e = p * r * r + r + 1.0f;
  // scale by 2^n through the exponent bits
  int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return e * scale;
}

// Projection (projection.cpp).
std::vector<torch::Tensor> project_forward(const torch::Tensor& means, const torch::Tensor& scales,
                                           const torch::Tensor& quats, const torch::Tensor& opacities,
                                           const torch::Tensor& viewmat, const torch::Tensor& K,
                                           int64_t width, int64_t height, double near, double far,
                                           const std::vector<double>& constants);

std::vector<torch::Tensor> project_backward(const torch::Tensor& means, const torch::Tensor& scales,
                                            const torch::Tensor& quats, const torch::Tensor& viewmat,
                                            const torch::Tensor& K, int64_t width, int64_t height,
                                            const torch::Tensor& radii, const torch::Tensor& conics,
                                            const torch::Tensor& v_means2d, const torch::Tensor& v_conics,
                                            const torch::Tensor& v_depths,
                                            const std::vector<double>& constants);

// Compositing (composite.cpp).
std::vector<torch::Tensor> composite_forward(const torch::Tensor& means2d, const torch::Tensor& conics,
                                             const torch::Tensor& depths, const torch::Tensor& opacities,
                                             const torch::Tensor& features, const torch::Tensor& radii,
                                             int64_t width, int64_t height, int64_t band_height,
                                             const std::vector<double>& constants);

std::vector<torch::Tensor> composite_backward(
    const torch::Tensor& means2d, const torch::Tensor& conics, const torch::Tensor& depths,
    const torch::Tensor& opacities, const torch::Tensor& features, const torch::Tensor& order,
    const torch::Tensor& band_start, const torch::Tensor& band_items, const torch::Tensor& slot_start,
    const torch::Tensor& boxes, const torch::Tensor& out_features, const torch::Tensor& out_depth,
    const torch::Tensor& final_T, const torch::Tensor& last_rank, const torch::Tensor& v_features,
    const torch::Tensor& v_depth, const torch::Tensor& v_alpha, int64_t width, int64_t height,
    int64_t band_height, const std::vector<double>& constants);

Constants unpack_constants(const std::vector<double>& c);

}  // namespace octosplat_raster
