// Python bindings of the CPU rasterizer kernel (loaded by octosplat.splat.rasterizer.cpu).
#include <omp.h>
#include <torch/extension.h>

#include "rasterizer.h"

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "OctoSplat CPU Gaussian rasterizer: EWA projection and front-to-back compositing, with backward";
  m.def("project_forward", &octosplat_raster::project_forward, "EWA projection of 3D Gaussians");
  m.def("project_backward", &octosplat_raster::project_backward, "Backward of project_forward");
  m.def("composite_forward", &octosplat_raster::composite_forward, "Depth-sorted alpha compositing");
  m.def("composite_backward", &octosplat_raster::composite_backward, "Backward of composite_forward");
  m.def("num_threads", []() { return omp_get_max_threads(); }, "OpenMP threads the kernel uses");
}
