#pragma once
/// @file buffer.hpp
/// The float store of volumes and projection stacks.

#include <cstddef>
#include <memory>
#include <type_traits>
#include <utility>
#include <vector>

namespace ct4d {

/// std::allocator, except that value-initialisation (resize(n)) leaves the elements
/// as they come. A reconstruction writes every voxel of its output, and zeroing a fresh
/// 512^3 volume on one thread takes longer than the whole GPU FDK. assign(n, x) and the
/// Volume constructors and ProjectionStack::allocate still fill (on all cores).
template <class T>
struct UninitAllocator : std::allocator<T> {
  template <class U>
  struct rebind {
    using other = UninitAllocator<U>;
  };
  UninitAllocator() noexcept = default;
  template <class U>
  UninitAllocator(const UninitAllocator<U>&) noexcept {}
  template <class U>
  void construct(U* p) noexcept(std::is_nothrow_default_constructible_v<U>) {
    ::new (static_cast<void*>(p)) U;
  }
  template <class U, class... A>
  void construct(U* p, A&&... a) {
    ::new (static_cast<void*>(p)) U(std::forward<A>(a)...);
  }
};

/// The pixel and voxel store of volumes and projection stacks: resize() does not
/// zero, fill_parallel() fills on all cores.
using FloatBuffer = std::vector<float, UninitAllocator<float>>;

/// Resizes `v` to `n` elements, every one set to `x`, the pages touched by all cores.
/// (Defined in parallel.cpp.)
void fill_parallel(FloatBuffer& v, std::size_t n, float x);

}  // namespace ct4d
