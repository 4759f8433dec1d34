#include "big_vector.h"

#include <cstdint>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace tv {
namespace big_memory {

namespace {
constexpr std::size_t kHugePage = std::size_t(2) << 20;

std::size_t round_up(std::size_t bytes) { return (bytes + kHugePage - 1) & ~(kHugePage - 1); }

void* small_allocate(std::size_t bytes, std::size_t alignment) {
  return alignment > __STDCPP_DEFAULT_NEW_ALIGNMENT__ ? ::operator new(bytes, std::align_val_t(alignment))
                                                      : ::operator new(bytes);
}

void small_release(void* p, std::size_t alignment) noexcept {
  if (alignment > __STDCPP_DEFAULT_NEW_ALIGNMENT__)
    ::operator delete(p, std::align_val_t(alignment));
  else
    ::operator delete(p);
}
}  // namespace

#if defined(__linux__)
void* allocate(std::size_t bytes, std::size_t alignment) {
  if (bytes < kHugeBytes) return small_allocate(bytes, alignment);
  const std::size_t size = round_up(bytes);
  // Map one huge page more than asked, keep the 2 MiB aligned part: a huge page needs
  // an aligned virtual range, and an unaligned map would lose one at each end.
  void* raw = mmap(nullptr, size + kHugePage, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (raw == MAP_FAILED) throw std::bad_alloc();
  const std::uintptr_t start = reinterpret_cast<std::uintptr_t>(raw);
  const std::uintptr_t aligned = (start + kHugePage - 1) & ~std::uintptr_t(kHugePage - 1);
  if (aligned > start) munmap(raw, aligned - start);
  const std::uintptr_t end = start + size + kHugePage;
  if (end > aligned + size) munmap(reinterpret_cast<void*>(aligned + size), end - (aligned + size));
  void* p = reinterpret_cast<void*>(aligned);
#if defined(MADV_HUGEPAGE)
  madvise(p, size, MADV_HUGEPAGE);  // advice only: without huge pages it still works
#endif
  return p;
}

void release(void* p, std::size_t bytes, std::size_t alignment) noexcept {
  if (p == nullptr) return;
  if (bytes < kHugeBytes) {
    small_release(p, alignment);
    return;
  }
  munmap(p, round_up(bytes));
}
#else
void* allocate(std::size_t bytes, std::size_t alignment) { return small_allocate(bytes, alignment); }
void release(void* p, std::size_t, std::size_t alignment) noexcept {
  if (p != nullptr) small_release(p, alignment);
}
#endif

}  // namespace big_memory
}  // namespace tv
