// The event kernel's forcing change as one XLA FFI call on the CPU (docs/model.md §10.4).
//
// The same update as ghz_jax/kernels/_event.py::forcing_change, in the same float32
// operations, one neighbour after another. In XLA its cost was the memory latency of two
// random lines per neighbour (its clock record and its slot), which the separate gather,
// scatter, add and schedule passes paid several times. Here every neighbour's lines are
// prefetched in a first pass, before any update, so that the misses overlap (prefetches
// interleaved with the updates did not help: BENCHMARKS.md); what is left is about as fast
// with the arrays in L2 as not, so the update is written without data-dependent branches.
// Built and loaded by ghz_jax/kernels/_native.py.
//
// Operands (each with the same leading batch dimensions, under vmap):
//   clock (N, 4) u32, slot (N,) s32, cells (B, C) s32, fill (B,) s32, lost (B,) pred:
//     EventState.clock and slot and the Calendar's fields, updated in place (aliased);
//   nb (L,) s32: the neighbours (sentinel: outside [0, N)), M = L / k per source;
//   d (k,) s32: +1 (the source entered the forcing state at t + 1) or -1 (left it);
//   scal (2,) s32: the step t and the calendar's end.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int32_t kNoEvent = 1 << 30;  // _calendar.NO_EVENT

float AsFloat(uint32_t u) {
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

uint32_t AsBits(float f) {
  uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
}

// floor(x) as int32 for x in [-2^31, 2^30), without a call or a branch.
int32_t Floor(float x) {
  const int32_t i = static_cast<int32_t>(x);
  return i - (static_cast<float>(i) > x);
}

// _event.event_steps of one record.
int32_t EventStep(float t_int, float r_f, int32_t t_c, uint32_t n_f) {
  const float n = static_cast<float>(n_f);
  const float q = r_f / (n_f ? n : 1.0f);
  const float t_f = n_f ? static_cast<float>(t_c) + q : INFINITY;
  const float ev = t_int < t_f ? t_int : t_f;
  const bool some = ev < static_cast<float>(kNoEvent);
  const int32_t step = Floor(some ? ev : 0.0f);
  return some ? step : kNoEvent;
}

// One run: every neighbour j in nb (M per source) has its forced clock consumed to t + 1 at
// its old count, its count changed by its source's d, and is rescheduled unless its event
// step stays the same (_calendar.schedule: its slot says "not in the wheel" unless the step
// falls in the window and its bucket has room; a full bucket is marked lost).
void ForceRun(uint32_t* clock, int32_t* slot, int32_t* cells, int32_t* fill, bool* lost,
              int64_t N, int64_t B, int64_t C, int32_t t, int32_t end, const int32_t* nb,
              const int32_t* d, int64_t L, int64_t M) {
  const float tiny = std::numeric_limits<float>::min();
  for (int64_t l = 0; l < L; ++l) {
    const int32_t j = nb[l];
    if (j >= 0 && j < N) {
      __builtin_prefetch(clock + 4 * static_cast<int64_t>(j), 1);
      __builtin_prefetch(slot + j, 1);
    }
  }
  const int32_t Bi = static_cast<int32_t>(B), Ci = static_cast<int32_t>(C);
  const int32_t start = end - Bi, base = ((start % Bi) + Bi) % Bi;
  int32_t spare_fill = 0, spare_cell = 0;
  bool spare_lost = false;
  const int64_t k = L / M;
  for (int64_t s = 0; s < k; ++s) {
    const uint32_t dl = static_cast<uint32_t>(d[s]);
    for (int64_t l = s * M; l < (s + 1) * M; ++l) {
      const int32_t j = nb[l];
      if (j < 0 || j >= N) continue;
      uint32_t* rec = clock + 4 * static_cast<int64_t>(j);
      const float t_int = AsFloat(rec[0]), r_f = AsFloat(rec[1]);
      const int32_t t_c = static_cast<int32_t>(rec[2]);
      const uint32_t n = rec[3];
      const float left = r_f - static_cast<float>(n) * static_cast<float>(t + 1 - t_c);
      const float r = left > tiny ? left : tiny;
      const int32_t t_c1 = t_c > t + 1 ? t_c : t + 1;
      const uint32_t n1 = n + dl;
      const int32_t before = EventStep(t_int, r_f, t_c, n);
      rec[1] = AsBits(r);
      rec[2] = static_cast<uint32_t>(t_c1);
      rec[3] = n1;
      const int32_t after = EventStep(t_int, r, t_c1, n1);
      // Branch-free: whether a neighbour moves, and into which bucket, is data-dependent
      // (mispredicted branches cost more than the spare writes).
      const bool moved = after != before, in = moved & (after >= start) & (after < end);
      int32_t b = base + (in ? after - start : 0);
      b = b >= Bi ? b - Bi : b;
      int32_t* f = in ? fill + b : &spare_fill;
      const int32_t pos = *f;
      const bool fits = in & (pos < Ci);
      *(fits ? cells + static_cast<int64_t>(b) * Ci + pos : &spare_cell) = j;
      *f = pos + fits;
      bool* lb = in ? lost + b : &spare_lost;
      *lb = *lb | (in & !fits);
      const int32_t old = slot[j];
      slot[j] = moved ? (fits ? b * Ci + pos : -1 - after) : old;
    }
  }
}

template <typename In, typename Out>
void CopyUnlessAliased(const In& in, Out& out) {
  if (in.untyped_data() != out->untyped_data())
    std::memcpy(out->untyped_data(), in.untyped_data(), in.size_bytes());
}

ffi::Error ForcingChangeImpl(ffi::Buffer<ffi::U32> clock_in, ffi::Buffer<ffi::S32> slot_in,
                             ffi::Buffer<ffi::S32> cells_in, ffi::Buffer<ffi::S32> fill_in,
                             ffi::Buffer<ffi::PRED> lost_in, ffi::Buffer<ffi::S32> nb,
                             ffi::Buffer<ffi::S32> d, ffi::Buffer<ffi::S32> scal,
                             ffi::Result<ffi::Buffer<ffi::U32>> clock_out,
                             ffi::Result<ffi::Buffer<ffi::S32>> slot_out,
                             ffi::Result<ffi::Buffer<ffi::S32>> cells_out,
                             ffi::Result<ffi::Buffer<ffi::S32>> fill_out,
                             ffi::Result<ffi::Buffer<ffi::PRED>> lost_out) {
  CopyUnlessAliased(clock_in, clock_out);
  CopyUnlessAliased(slot_in, slot_out);
  CopyUnlessAliased(cells_in, cells_out);
  CopyUnlessAliased(fill_in, fill_out);
  CopyUnlessAliased(lost_in, lost_out);
  const auto cd = clock_in.dimensions();
  if (cd.size() < 2 || cd[cd.size() - 1] != 4)
    return ffi::Error::InvalidArgument("ghz_jax_forcing_change: clock must be (..., N, 4)");
  const int64_t N = cd[cd.size() - 2];
  const int64_t runs = N ? static_cast<int64_t>(clock_in.element_count()) / (4 * N) : 0;
  const int64_t B = static_cast<int64_t>(fill_in.element_count()) / (runs ? runs : 1);
  const int64_t C = B ? static_cast<int64_t>(cells_in.element_count()) / (runs * B) : 0;
  const int64_t L = static_cast<int64_t>(nb.element_count()) / (runs ? runs : 1);
  const int64_t k = static_cast<int64_t>(d.element_count()) / (runs ? runs : 1);
  if (runs == 0 || k == 0 || L % k != 0 ||
      static_cast<int64_t>(slot_in.element_count()) != runs * N ||
      static_cast<int64_t>(scal.element_count()) != 2 * runs)
    return ffi::Error::InvalidArgument("ghz_jax_forcing_change: inconsistent operand shapes");
  const int64_t M = L / k;
  for (int64_t g = 0; g < runs; ++g)
    ForceRun(clock_out->typed_data() + g * N * 4, slot_out->typed_data() + g * N,
             cells_out->typed_data() + g * B * C, fill_out->typed_data() + g * B,
             lost_out->typed_data() + g * B, N, B, C, scal.typed_data()[2 * g],
             scal.typed_data()[2 * g + 1], nb.typed_data() + g * L, d.typed_data() + g * k, L, M);
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(GhzForcingChange, ForcingChangeImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::U32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::PRED>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::U32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::PRED>>());
