// Builds without CUDA: the CUDA engine is not there.
#include "ct4d/core/errors.hpp"
#include "engine.hpp"

namespace ct4d::restore::detail {

std::unique_ptr<Engine> make_cuda_engine(const LevelProblem&, int) {
  throw DeviceError("restore: this build has no CUDA backend (built without nvcc or with CT4D_WITH_CUDA=OFF)");
}

std::unique_ptr<Engine> make_cuda_image_engine(const ImageProblem&, int) {
  throw DeviceError("restore: this build has no CUDA backend (built without nvcc or with CT4D_WITH_CUDA=OFF)");
}

}  // namespace ct4d::restore::detail
