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
      release();
      take(o);
    }
    return *this;
  }
  ~SmallVector() { release(); }

  std::size_t size() const { return size_; }
  bool empty() const { return size_ == 0; }
  // One load: data_ always points at the elements, inline or on the heap (a "heap or
  // inline" test at every element access was 2% of a dragon run's instructions).
  T* data() { return data_; }
  const T* data() const { return data_; }
  T* begin() { return data_; }
  T* end() { return data_ + size_; }
  const T* begin() const { return data_; }
  const T* end() const { return data_ + size_; }
  T& operator[](std::size_t i) { return data_[i]; }
  const T& operator[](std::size_t i) const { return data_[i]; }
  T& front() { return data_[0]; }
  const T& front() const { return data_[0]; }
  T& back() { return data_[size_ - 1]; }
  const T& back() const { return data_[size_ - 1]; }

  // Keeps the storage: a cleared scratch polygon is refilled without allocating.
  void clear() { size_ = 0; }
  void reserve(std::size_t n) {
    if (n > cap_) grow(n);
  }
  void resize(std::size_t n) {
    reserve(n);
    if (n > size_) std::memset(static_cast<void*>(data_ + size_), 0, (n - size_) * sizeof(T));
    size_ = std::uint32_t(n);
  }
  void push_back(const T& v) {
    if (size_ == cap_) {
      const T copy = v;  // v may live in this vector
      grow(2 * std::size_t(cap_));
      data_[size_++] = copy;
      return;
    }
    data_[size_++] = v;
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
    T* d = data_;
    for (std::size_t i = 0; i < n; ++i) d[i] = first[i];
    size_ = std::uint32_t(n);
  }
  void swap(SmallVector& o) noexcept {
    SmallVector tmp(std::move(o));
    o = std::move(*this);
    *this = std::move(tmp);
  }

 private:
  bool on_heap() const { return data_ != inline_; }
  void release() noexcept {
    if (on_heap()) std::free(data_);
    data_ = inline_;
    cap_ = kInline;
  }
  void grow(std::size_t n) {
    T* fresh = static_cast<T*>(std::malloc(n * sizeof(T)));
    if (!fresh) throw std::bad_alloc();
    std::memcpy(static_cast<void*>(fresh), data_, size_ * sizeof(T));
    if (on_heap()) std::free(data_);
    data_ = fresh;
    cap_ = std::uint32_t(n);
  }
  // Leaves `o` empty (inline): its heap block, if any, is taken over. Expects this
  // vector inline. Inline elements are copied as the whole fixed-size array: a few
  // vector moves, where a copy of size_ elements was a call into libc's memcpy.
  void take(SmallVector& o) noexcept {
    size_ = o.size_;
    if (o.on_heap()) {
      data_ = o.data_;
      cap_ = o.cap_;
      o.data_ = o.inline_;
      o.cap_ = kInline;
    } else {
      std::memcpy(static_cast<void*>(inline_), o.inline_, sizeof inline_);
    }
    o.size_ = 0;
  }

  T* data_ = inline_;  // inline_ while the elements fit there, else a malloc'd block
  std::uint32_t size_ = 0;
  std::uint32_t cap_ = kInline;
  T inline_[kInline];
};

template <class T, std::uint32_t N>
void swap(SmallVector<T, N>& a, SmallVector<T, N>& b) noexcept {
  a.swap(b);
}

}  // namespace tv
