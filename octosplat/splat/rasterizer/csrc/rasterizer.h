// Differentiable Gaussian rasterizer, CPU kernel: shared declarations and small inline functions.
// Portable C++17 + OpenMP (x86_64 and aarch64); vectorised by the compiler, no intrinsics.
#pragma once

#include <ATen/ATen.h>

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

// Loops over Gaussians run in parallel only from this many iterations on: below it a parallel
// region costs more than it saves, and far more on a machine whose cores are all busy.
constexpr int64_t kParallelMin = 32768;

// Eight-lane float vectors through the GCC/Clang vector extension: portable SIMD without
// intrinsics (AVX2/AVX-512 on x86_64, two NEON registers on aarch64, SSE pairs elsewhere).
constexpr int32_t kLanes = 8;
#if defined(__GNUC__) && !defined(__clang__)
// The functions below are internal (static inline), so the ABI note for 32-byte vectors on targets
// without AVX does not apply.
#pragma GCC diagnostic ignored "-Wpsabi"
#endif
typedef float v8f __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));

static inline v8f load8(const float* p) {
  v8f v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
static inline v8i load8(const int32_t* p) {
  v8i v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
static inline void store8(float* p, v8f v) { std::memcpy(p, &v, sizeof(v)); }
static inline void store8(int32_t* p, v8i v) { std::memcpy(p, &v, sizeof(v)); }
static inline v8f splat8(float x) { return v8f{x, x, x, x, x, x, x, x}; }
static inline v8i splat8i(int32_t x) { return v8i{x, x, x, x, x, x, x, x}; }
static inline float hsum8(v8f v) {
  return ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]));
}
static inline int32_t hsum8(v8i v) { return v[0] + v[1] + v[2] + v[3] + v[4] + v[5] + v[6] + v[7]; }

// exp(x) per lane for x <= 0 (Cephes expf polynomial, relative error about 2e-7, branch-free).
// Arguments below -87 give about 1e-38.
static inline v8f exp8(v8f x) {
  const v8f lo = splat8(-87.0f);
  x = x < lo ? lo : x;
  const v8f magic = splat8(12582912.0f);  // 1.5 * 2^23: adding and subtracting rounds to an integer
  const v8f n = (x * 1.44269504088896341f + magic) - magic;
  v8f r = x - n * 0.693359375f;
  r = r + n * 2.12194440e-4f;
  v8f p = splat8(1.9875691500e-4f);
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  const v8f e = p * r * r + r + 1.0f;
  const v8i bits = (__builtin_convertvector(n, v8i) + 127) << 23;
  v8f scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return e * scale;
}

// Projection (projection.cpp).
std::vector<at::Tensor> project_forward(const at::Tensor& means, const at::Tensor& scales,
                                           const at::Tensor& quats, const at::Tensor& opacities,
                                           const at::Tensor& viewmat, const at::Tensor& K,
                                           int64_t width, int64_t height, double near, double far,
                                           const std::vector<double>& constants, bool pre_cull);

std::vector<at::Tensor> project_backward(const at::Tensor& means, const at::Tensor& scales,
                                            const at::Tensor& quats, const at::Tensor& viewmat,
                                            const at::Tensor& K, int64_t width, int64_t height,
                                            const at::Tensor& radii, const at::Tensor& conics,
                                            const at::Tensor& v_means2d, const at::Tensor& v_conics,
                                            const at::Tensor& v_depths,
                                            const std::vector<double>& constants);

// Compositing (composite.cpp).
std::vector<at::Tensor> composite_forward(const at::Tensor& means2d, const at::Tensor& conics,
                                             const at::Tensor& depths, const at::Tensor& opacities,
                                             const at::Tensor& features, const at::Tensor& radii,
                                             int64_t width, int64_t height, int64_t band_height,
                                             const std::vector<double>& constants);

std::vector<at::Tensor> composite_backward(
    const at::Tensor& order, const at::Tensor& band_start, const at::Tensor& band_items,
    const at::Tensor& slot_start, const at::Tensor& splats, const at::Tensor& channels,
    const at::Tensor& out_features, const at::Tensor& out_depth, const at::Tensor& final_T,
    const at::Tensor& last_rank, const at::Tensor& v_features, const at::Tensor& v_depth,
    const at::Tensor& v_alpha, int64_t num_gaussians, int64_t width, int64_t height, int64_t band_height,
    const std::vector<double>& constants);

Constants unpack_constants(const std::vector<double>& c);

}  // namespace octosplat_raster
