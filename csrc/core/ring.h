// The vertex list of a convex polygon, with room for a few vertices inside the object.
//
// Why not std::vector: the engine makes and drops polygons by the hundred thousand (every
// cut makes two, every merge drops several), and nearly all have at most 8 vertices. A
// vector allocates each one on the heap, and malloc, free and the page faults of fresh
// memory took a tenth of a dragon run. Here a polygon of up to kInline vertices lives in
// the object; longer ones move to the heap and stay there. Vertices must be trivially
// copyable: they are moved with memcpy.
#pragma once

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <new>
#include <type_traits>

namespace tv {

template <class T, std::uint32_t kInline>
class SmallVector {
  static_assert(std::is_trivially_copyable<T>::value, "SmallVector moves its elements with memcpy");

 public:
  SmallVector() = default;
  explicit SmallVector(std::size_t n) { resize(n); }
  SmallVector(const SmallVector& o) { assign(o.begin(), o.end()); }
  SmallVector(SmallVector&& o) noexcept { take(o); }
  SmallVector& operator=(const SmallVector& o) {
    if (this != &o) assign(o.begin(), o.end());
    return *this;
  }
  SmallVector& operator=(SmallVector&& o) noexcept {
    if (this != &o) {
      std::free(heap_);
      heap_ = nullptr;
      cap_ = kInline;
      take(o);
    }
    return *this;
  }
  ~SmallVector() { std::free(heap_); }

  std::size_t size() const { return size_; }
  bool empty() const { return size_ == 0; }
  T* data() { return heap_ ? heap_ : inline_; }
  const T* data() const { return heap_ ? heap_ : inline_; }
  T* begin() { return data(); }
  T* end() { return data() + size_; }
  const T* begin() const { return data(); }
  const T* end() const { return data() + size_; }
  T& operator[](std::size_t i) { return data()[i]; }
  const T& operator[](std::size_t i) const { return data()[i]; }
  T& front() { return data()[0]; }
  const T& front() const { return data()[0]; }
  T& back() { return data()[size_ - 1]; }
  const T& back() const { return data()[size_ - 1]; }

  // Keeps the storage: a cleared scratch polygon is refilled without allocating.
  void clear() { size_ = 0; }
  void reserve(std::size_t n) {
    if (n > cap_) grow(n);
  }
  void resize(std::size_t n) {
    reserve(n);
    if (n > size_) std::memset(static_cast<void*>(data() + size_), 0, (n - size_) * sizeof(T));
    size_ = std::uint32_t(n);
  }
  void push_back(const T& v) {
    if (size_ == cap_) {
      const T copy = v;  // v may live in this vector
      grow(2 * std::size_t(cap_));
      data()[size_++] = copy;
      return;
    }
    data()[size_++] = v;
  }
  void pop_back() { --size_; }
  T* erase(T* at) {
    std::memmove(static_cast<void*>(at), at + 1, std::size_t(end() - at - 1) * sizeof(T));
    --size_;
    return at;
  }
  template <class It>
  void assign(It first, It last) {
    const std::size_t n = std::size_t(last - first);
    reserve(n);
    T* d = data();
    for (std::size_t i = 0; i < n; ++i) d[i] = first[i];
    size_ = std::uint32_t(n);
  }
  void swap(SmallVector& o) noexcept {
    SmallVector tmp(std::move(o));
    o = std::move(*this);
    *this = std::move(tmp);
  }

 private:
  void grow(std::size_t n) {
    T* fresh = static_cast<T*>(std::malloc(n * sizeof(T)));
    if (!fresh) throw std::bad_alloc();
    std::memcpy(static_cast<void*>(fresh), data(), size_ * sizeof(T));
    std::free(heap_);
    heap_ = fresh;
    cap_ = std::uint32_t(n);
  }
  // Leaves `o` empty (inline): its heap block, if any, is taken over.
  void take(SmallVector& o) noexcept {
    size_ = o.size_;
    if (o.heap_) {
      heap_ = o.heap_;
      cap_ = o.cap_;
      o.heap_ = nullptr;
      o.cap_ = kInline;
    } else {
      std::memcpy(static_cast<void*>(inline_), o.inline_, size_ * sizeof(T));
    }
    o.size_ = 0;
  }

  T* heap_ = nullptr;  // null while the elements fit inline
  std::uint32_t size_ = 0;
  std::uint32_t cap_ = kInline;
  T inline_[kInline];
};

template <class T, std::uint32_t N>
void swap(SmallVector<T, N>& a, SmallVector<T, N>& b) noexcept {
  a.swap(b);
}

}  // namespace tv
