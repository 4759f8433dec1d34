// Arrays that grow to tens or hundreds of megabytes in one big beam (the per-triangle
// planes, the VBVH's polygons and nodes, the provenance records, the output).
//
// Why: glibc serves such blocks with fresh mmaps and gives them back on free, so every
// call first-touches its memory again, one 4 KiB page fault at a time. On the 1.6M-
// triangle dragon that was 146k faults and 0.39 s of kernel time in a 2.2 s beam, and
// this machine's transparent huge pages are "madvise" only. Blocks of kHugeBytes or more
// are therefore mapped here, 2 MiB aligned, and advised as huge pages: a fault per 2 MiB.
// Smaller blocks (every shadow beam's) go to operator new as before.
#pragma once

#include <cstddef>
#include <new>
#include <vector>

namespace tv {

namespace big_memory {
constexpr std::size_t kHugeBytes = std::size_t(4) << 20;
void* allocate(std::size_t bytes, std::size_t alignment);
void release(void* p, std::size_t bytes, std::size_t alignment) noexcept;
}  // namespace big_memory

template <class T>
struct BigAllocator {
  using value_type = T;
  BigAllocator() = default;
  template <class U>
  BigAllocator(const BigAllocator<U>&) noexcept {}
  T* allocate(std::size_t n) {
    if (n > std::size_t(-1) / sizeof(T)) throw std::bad_array_new_length();
    return static_cast<T*>(big_memory::allocate(n * sizeof(T), alignof(T)));
  }
  void deallocate(T* p, std::size_t n) noexcept { big_memory::release(p, n * sizeof(T), alignof(T)); }
  template <class U>
  bool operator==(const BigAllocator<U>&) const noexcept {
    return true;
  }
  template <class U>
  bool operator!=(const BigAllocator<U>&) const noexcept {
    return false;
  }
};

template <class T>
using BigVector = std::vector<T, BigAllocator<T>>;

}  // namespace tv
