// XLA FFI handlers that run the backbone's VALID convolutions with oneDNN (issue #18).
//
// Four handlers, for a VALID 2-D convolution of stride s (no dilation, no groups), with
// the tensors laid out as JAX holds them: activations NHWC, weights HWIO, bias [O]:
//
//   jaxdrive_onednn_conv_fwd          (x, w, b f32) -> y        attrs stride, relu
//   jaxdrive_onednn_conv_bwd_data     (g, w)        -> dx       attr stride
//   jaxdrive_onednn_conv_bwd_weights  (x, g)        -> (dw f32, db f32)  attr stride
//   jaxdrive_onednn_conv_relu_bwd_weights (x, g, y) -> (dw f32, db f32, gz)  attr stride
//
// The last is the backward of relu(conv(x) + b) = y: gz = g where y > 0, else 0 (ReLU's
// gradient, by oneDNN's eltwise backward on y), then the weight and bias gradients from gz;
// gz is returned for the backward-data call. Doing the mask here, under the same lock,
// keeps XLA from running it on its own threads beside a oneDNN call (the two thread pools
// then fight over the cores; measured as the slowest elementwise ops of the step).
//
// x, w, g: f32 or bf16 (oneDNN accumulates in f32 either way); y and dx: f32 or bf16, as
// the result buffer says. relu = 1 applies max(., 0) to the forward's output as a oneDNN
// post-op (on the f32 sums, before any conversion), so the ReLU after each backbone layer
// costs no pass of its own over the activation. Shapes come from the buffers of each call,
// so any batch size works; a primitive is built once per (handler, shapes, dtypes, relu) and
// kept in a static map.
//
// Layouts: the buffers exchanged with XLA are plain NHWC / HWIO. The weights (and the
// weight gradient) go through oneDNN's preferred blocked layout (format_tag::any), with a
// reorder into / out of HWIO per call; activations stay NHWC (oneDNN's AVX-512 / AMX
// kernels read NHWC directly, and reordering the large activation maps would cost more
// than the small weights).
//
// Threading: the pip build of oneDNN runs its parallel loops on OpenMP (GNU libgomp),
// OMP_NUM_THREADS threads, default the cores the process may run on. One mutex
// serialises every oneDNN call of the process (primitive creation and execution): each
// call already uses all cores, and two XLA threads each starting an OpenMP team at once
// would oversubscribe them.

#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <tuple>

#include "oneapi/dnnl/dnnl.hpp"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;
using dnnl::memory;
using Dt = dnnl::memory::data_type;
using Tag = dnnl::memory::format_tag;

namespace {

std::mutex& Lock() {
  static std::mutex mutex;
  return mutex;
}

dnnl::engine& Engine() {
  static dnnl::engine engine(dnnl::engine::kind::cpu, 0);
  return engine;
}

dnnl::stream& Stream() {
  static dnnl::stream stream(Engine());
  return stream;
}

bool ToDnnl(ffi::DataType type, Dt* out) {
  switch (type) {
    case ffi::DataType::F32:
      *out = Dt::f32;
      return true;
    case ffi::DataType::BF16:
      *out = Dt::bf16;
      return true;
    default:
      return false;
  }
}

// One convolution: N x H x W x C input, KH x KW x C x O weights, stride S, VALID.
struct Geometry {
  int64_t n, h, w, c, o, kh, kw, s, oh, ow;

  memory::dims Src() const { return {n, c, h, w}; }
  memory::dims Weights() const { return {o, c, kh, kw}; }
  memory::dims Dst() const { return {n, o, oh, ow}; }
  memory::dims Strides() const { return {s, s}; }
  memory::dims PadL() const { return {0, 0}; }
  // VALID: rows / columns past the last window are not read; oneDNN's shape check wants
  // (H - KH + pad_l + pad_r) / S + 1 == OH exactly, so the right padding is <= 0.
  memory::dims PadR() const { return {(oh - 1) * s + kh - h, (ow - 1) * s + kw - w}; }
};

using Key = std::tuple<int, int64_t, int64_t, int64_t, int64_t, int64_t, int64_t, int64_t,
                       int64_t, int, int, int, bool>;

Key MakeKey(int kind, const Geometry& g, Dt a, Dt b, Dt c, bool relu = false) {
  return Key(kind, g.n, g.h, g.w, g.c, g.o, g.kh, g.kw, g.s, static_cast<int>(a),
             static_cast<int>(b), static_cast<int>(c), relu);
}

dnnl::primitive_attr Attr(bool relu = false) {
  dnnl::primitive_attr attr;
  // Exact f32 (no implicit down-conversion, whatever ONEDNN_DEFAULT_FPMATH_MODE says).
  attr.set_fpmath_mode(dnnl::fpmath_mode::strict);
  if (relu) {
    dnnl::post_ops ops;
    ops.append_eltwise(dnnl::algorithm::eltwise_relu, 0.f, 0.f);  // max(v, 0): alpha 0
    attr.set_post_ops(ops);
  }
  return attr;
}

memory::desc Nhwc(const memory::dims& dims, Dt type) { return memory::desc(dims, type, Tag::nhwc); }
memory::desc Hwio(const Geometry& g, Dt type) { return memory::desc(g.Weights(), type, Tag::hwio); }
memory::desc AnyWeights(const Geometry& g, Dt type) {
  return memory::desc(g.Weights(), type, Tag::any);
}

// A reorder between the user's HWIO weights and the primitive's layout, where they differ.
struct WeightsLayout {
  memory::desc user, inner;
  bool reorder = false;
  dnnl::reorder prim;
  memory buffer;  // the weights in the primitive's layout (a cached scratch buffer)

  void Init(const memory::desc& user_md, const memory::desc& inner_md, bool to_inner) {
    user = user_md;
    inner = inner_md;
    reorder = inner_md != user_md;
    if (reorder) {
      buffer = memory(inner_md, Engine());
      prim = to_inner ? dnnl::reorder(dnnl::reorder::primitive_desc(Engine(), user_md, Engine(), inner_md))
                      : dnnl::reorder(dnnl::reorder::primitive_desc(Engine(), inner_md, Engine(), user_md));
    }
  }

  // The user's weights at `data` as the primitive reads them (reordered into `buffer` if needed).
  memory In(void* data) {
    memory user_mem(user, Engine(), data);
    if (!reorder) return user_mem;
    prim.execute(Stream(), user_mem, buffer);
    return buffer;
  }
};

struct Forward {
  dnnl::convolution_forward prim;
  memory::desc src, bias, dst;
  WeightsLayout weights;
};

struct BackwardData {
  dnnl::convolution_backward_data prim;
  memory::desc diff_src, diff_dst;
  WeightsLayout weights;
};

struct BackwardWeights {
  dnnl::convolution_backward_weights prim;
  memory::desc src, diff_dst, diff_bias;
  WeightsLayout diff_weights;
};

// ReLU's backward from its output: diff_src = diff_dst where dst > 0, else 0.
struct ReluBackward {
  dnnl::eltwise_backward prim;
  memory::desc data;
};

// The cached entry for `key`, built by build() on first use. Called under Lock().
template <typename T, typename Build>
T& Cached(std::map<Key, std::unique_ptr<T>>& cache, const Key& key, Build&& build) {
  auto it = cache.find(key);
  if (it == cache.end()) it = cache.emplace(key, build()).first;
  return *it->second;
}

struct FwdArgs {
  Geometry g;
  Dt x, w, y;
  bool relu;
};

std::unique_ptr<Forward> BuildForward(const FwdArgs& a) {
  const Geometry& g = a.g;
  auto entry = std::make_unique<Forward>();
  entry->src = Nhwc(g.Src(), a.x);
  entry->bias = memory::desc({g.o}, Dt::f32, Tag::x);
  entry->dst = Nhwc(g.Dst(), a.y);
  dnnl::convolution_forward::primitive_desc pd(
      Engine(), dnnl::prop_kind::forward_training, dnnl::algorithm::convolution_direct, entry->src,
      AnyWeights(g, a.w), entry->bias, entry->dst, g.Strides(), g.PadL(), g.PadR(), Attr(a.relu));
  entry->weights.Init(Hwio(g, a.w), pd.weights_desc(), /*to_inner=*/true);
  entry->prim = dnnl::convolution_forward(pd);
  return entry;
}

// The forward descriptor that backward primitives take as a hint (compute dtype throughout).
dnnl::convolution_forward::primitive_desc Hint(const Geometry& g, Dt type) {
  return dnnl::convolution_forward::primitive_desc(
      Engine(), dnnl::prop_kind::forward_training, dnnl::algorithm::convolution_direct,
      Nhwc(g.Src(), type), AnyWeights(g, type), Nhwc(g.Dst(), type), g.Strides(), g.PadL(),
      g.PadR(), Attr());
}

struct BwdDataArgs {
  Geometry g;
  Dt g_dt, w, dx;
};

std::unique_ptr<BackwardData> BuildBackwardData(const BwdDataArgs& a) {
  const Geometry& g = a.g;
  auto entry = std::make_unique<BackwardData>();
  entry->diff_src = Nhwc(g.Src(), a.dx);
  entry->diff_dst = Nhwc(g.Dst(), a.g_dt);
  dnnl::convolution_backward_data::primitive_desc pd(
      Engine(), dnnl::algorithm::convolution_direct, entry->diff_src, AnyWeights(g, a.w),
      entry->diff_dst, g.Strides(), g.PadL(), g.PadR(), Hint(g, a.w), Attr());
  entry->weights.Init(Hwio(g, a.w), pd.weights_desc(), /*to_inner=*/true);
  entry->prim = dnnl::convolution_backward_data(pd);
  return entry;
}

struct BwdWeightsArgs {
  Geometry g;
  Dt x, g_dt;
};

std::unique_ptr<BackwardWeights> BuildBackwardWeights(const BwdWeightsArgs& a) {
  const Geometry& g = a.g;
  auto entry = std::make_unique<BackwardWeights>();
  entry->src = Nhwc(g.Src(), a.x);
  entry->diff_dst = Nhwc(g.Dst(), a.g_dt);
  entry->diff_bias = memory::desc({g.o}, Dt::f32, Tag::x);
  dnnl::convolution_backward_weights::primitive_desc pd(
      Engine(), dnnl::algorithm::convolution_direct, entry->src, AnyWeights(g, Dt::f32),
      entry->diff_bias, entry->diff_dst, g.Strides(), g.PadL(), g.PadR(), Hint(g, a.x), Attr());
  entry->diff_weights.Init(Hwio(g, Dt::f32), pd.diff_weights_desc(), /*to_inner=*/false);
  entry->prim = dnnl::convolution_backward_weights(pd);
  return entry;
}

std::unique_ptr<ReluBackward> BuildReluBackward(const Geometry& g, Dt type) {
  auto entry = std::make_unique<ReluBackward>();
  entry->data = Nhwc(g.Dst(), type);
  const auto alg = dnnl::algorithm::eltwise_relu_use_dst_for_bwd;
  dnnl::eltwise_forward::primitive_desc hint(Engine(), dnnl::prop_kind::forward_training, alg,
                                             entry->data, entry->data, 0.f, 0.f);
  dnnl::eltwise_backward::primitive_desc pd(Engine(), alg, entry->data, entry->data, entry->data,
                                            0.f, 0.f, hint);
  entry->prim = dnnl::eltwise_backward(pd);
  return entry;
}

ffi::Error CheckGeometry(const Geometry& g) {
  if (g.s < 1 || g.kh < 1 || g.kw < 1 || g.oh < 1 || g.ow < 1 || (g.h - g.kh) / g.s + 1 != g.oh ||
      (g.w - g.kw) / g.s + 1 != g.ow) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv: shapes are not a VALID convolution");
  }
  return ffi::Error::Success();
}

template <typename Fn>
ffi::Error Guarded(Fn&& fn) {
  try {
    std::lock_guard<std::mutex> lock(Lock());
    fn();
    Stream().wait();
  } catch (const dnnl::error& e) {
    return ffi::Error::Internal(std::string("jaxdrive onednn conv: oneDNN: ") + e.what());
  } catch (const std::exception& e) {
    return ffi::Error::Internal(std::string("jaxdrive onednn conv: ") + e.what());
  }
  return ffi::Error::Success();
}

ffi::Error ConvFwd(ffi::AnyBuffer x, ffi::AnyBuffer w, ffi::Buffer<ffi::F32> b,
                   ffi::Result<ffi::AnyBuffer> y, int64_t stride, int64_t relu) {
  auto xd = x.dimensions(), wd = w.dimensions(), yd = y->dimensions();
  if (xd.size() != 4 || wd.size() != 4 || yd.size() != 4 || b.dimensions().size() != 1) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv fwd: expected NHWC x, HWIO w, [O] b");
  }
  FwdArgs args{{xd[0], xd[1], xd[2], xd[3], wd[3], wd[0], wd[1], stride, yd[1], yd[2]}, {}, {}, {}, relu != 0};
  if (!ToDnnl(x.element_type(), &args.x) || !ToDnnl(w.element_type(), &args.w) ||
      !ToDnnl(y->element_type(), &args.y)) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv fwd: dtypes must be f32 or bf16");
  }
  const Geometry& g = args.g;
  if (wd[2] != g.c || yd[0] != g.n || yd[3] != g.o || b.dimensions()[0] != g.o) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv fwd: mismatched shapes");
  }
  if (auto err = CheckGeometry(g); !err.success()) return err;
  return Guarded([&] {
    static std::map<Key, std::unique_ptr<Forward>> cache;
    Forward& e = Cached(cache, MakeKey(0, g, args.x, args.w, args.y, args.relu), [&] { return BuildForward(args); });
    memory src(e.src, Engine(), x.untyped_data());
    memory bias(e.bias, Engine(), b.untyped_data());
    memory dst(e.dst, Engine(), y->untyped_data());
    memory weights = e.weights.In(w.untyped_data());
    e.prim.execute(Stream(), {{DNNL_ARG_SRC, src},
                              {DNNL_ARG_WEIGHTS, weights},
                              {DNNL_ARG_BIAS, bias},
                              {DNNL_ARG_DST, dst}});
  });
}

ffi::Error ConvBwdData(ffi::AnyBuffer gy, ffi::AnyBuffer w, ffi::Result<ffi::AnyBuffer> dx,
                       int64_t stride) {
  auto gd = gy.dimensions(), wd = w.dimensions(), xd = dx->dimensions();
  if (gd.size() != 4 || wd.size() != 4 || xd.size() != 4) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv bwd data: expected NHWC g, HWIO w");
  }
  BwdDataArgs args{{xd[0], xd[1], xd[2], xd[3], wd[3], wd[0], wd[1], stride, gd[1], gd[2]}, {}, {}, {}};
  if (!ToDnnl(gy.element_type(), &args.g_dt) || !ToDnnl(w.element_type(), &args.w) ||
      !ToDnnl(dx->element_type(), &args.dx)) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv bwd data: dtypes must be f32 or bf16");
  }
  const Geometry& g = args.g;
  if (wd[2] != g.c || gd[0] != g.n || gd[3] != g.o) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv bwd data: mismatched shapes");
  }
  if (auto err = CheckGeometry(g); !err.success()) return err;
  return Guarded([&] {
    static std::map<Key, std::unique_ptr<BackwardData>> cache;
    BackwardData& e = Cached(cache, MakeKey(1, g, args.g_dt, args.w, args.dx), [&] { return BuildBackwardData(args); });
    memory diff_dst(e.diff_dst, Engine(), gy.untyped_data());
    memory diff_src(e.diff_src, Engine(), dx->untyped_data());
    memory weights = e.weights.In(w.untyped_data());
    e.prim.execute(Stream(), {{DNNL_ARG_DIFF_DST, diff_dst},
                              {DNNL_ARG_WEIGHTS, weights},
                              {DNNL_ARG_DIFF_SRC, diff_src}});
  });
}

// The checks and arguments shared by the two weight-gradient handlers.
ffi::Error BwdWeightsCheck(ffi::AnyBuffer x, ffi::AnyBuffer gy, ffi::Result<ffi::Buffer<ffi::F32>>& dw,
                           ffi::Result<ffi::Buffer<ffi::F32>>& db, int64_t stride, BwdWeightsArgs* args) {
  auto xd = x.dimensions(), gd = gy.dimensions(), wd = dw->dimensions();
  if (xd.size() != 4 || gd.size() != 4 || wd.size() != 4 || db->dimensions().size() != 1) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv bwd weights: expected NHWC x, NHWC g");
  }
  *args = {{xd[0], xd[1], xd[2], xd[3], wd[3], wd[0], wd[1], stride, gd[1], gd[2]}, {}, {}};
  if (!ToDnnl(x.element_type(), &args->x) || !ToDnnl(gy.element_type(), &args->g_dt)) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv bwd weights: dtypes must be f32 or bf16");
  }
  const Geometry& g = args->g;
  if (wd[2] != g.c || gd[0] != g.n || gd[3] != g.o || db->dimensions()[0] != g.o) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv bwd weights: mismatched shapes");
  }
  return CheckGeometry(g);
}

// Weight and bias gradients from the output gradient at `gz` (called under Lock()).
void RunBwdWeights(const BwdWeightsArgs& args, void* x, void* gz, void* dw, void* db) {
  static std::map<Key, std::unique_ptr<BackwardWeights>> cache;
  BackwardWeights& e =
      Cached(cache, MakeKey(2, args.g, args.x, args.g_dt, Dt::f32), [&] { return BuildBackwardWeights(args); });
  memory src(e.src, Engine(), x);
  memory diff_dst(e.diff_dst, Engine(), gz);
  memory diff_bias(e.diff_bias, Engine(), db);
  memory user(e.diff_weights.user, Engine(), dw);
  memory diff_weights = e.diff_weights.reorder ? e.diff_weights.buffer : user;
  e.prim.execute(Stream(), {{DNNL_ARG_SRC, src},
                            {DNNL_ARG_DIFF_DST, diff_dst},
                            {DNNL_ARG_DIFF_WEIGHTS, diff_weights},
                            {DNNL_ARG_DIFF_BIAS, diff_bias}});
  if (e.diff_weights.reorder) e.diff_weights.prim.execute(Stream(), e.diff_weights.buffer, user);
}

ffi::Error ConvBwdWeights(ffi::AnyBuffer x, ffi::AnyBuffer gy, ffi::Result<ffi::Buffer<ffi::F32>> dw,
                          ffi::Result<ffi::Buffer<ffi::F32>> db, int64_t stride) {
  BwdWeightsArgs args;
  if (auto err = BwdWeightsCheck(x, gy, dw, db, stride, &args); !err.success()) return err;
  return Guarded([&] { RunBwdWeights(args, x.untyped_data(), gy.untyped_data(), dw->untyped_data(), db->untyped_data()); });
}

ffi::Error ConvReluBwdWeights(ffi::AnyBuffer x, ffi::AnyBuffer gy, ffi::AnyBuffer y,
                              ffi::Result<ffi::Buffer<ffi::F32>> dw, ffi::Result<ffi::Buffer<ffi::F32>> db,
                              ffi::Result<ffi::AnyBuffer> gz, int64_t stride) {
  BwdWeightsArgs args;
  if (auto err = BwdWeightsCheck(x, gy, dw, db, stride, &args); !err.success()) return err;
  if (y.element_type() != gy.element_type() || gz->element_type() != gy.element_type() ||
      y.dimensions().size() != 4 || gz->dimensions().size() != 4) {
    return ffi::Error::InvalidArgument("jaxdrive onednn conv relu bwd weights: y and gz must be g's dtype, NHWC");
  }
  for (int i = 0; i < 4; ++i) {
    if (y.dimensions()[i] != gy.dimensions()[i] || gz->dimensions()[i] != gy.dimensions()[i]) {
      return ffi::Error::InvalidArgument("jaxdrive onednn conv relu bwd weights: y, g and gz shapes differ");
    }
  }
  return Guarded([&] {
    static std::map<Key, std::unique_ptr<ReluBackward>> cache;
    ReluBackward& r = Cached(cache, MakeKey(3, args.g, args.g_dt, args.g_dt, args.g_dt),
                             [&] { return BuildReluBackward(args.g, args.g_dt); });
    memory dst(r.data, Engine(), y.untyped_data());
    memory diff_dst(r.data, Engine(), gy.untyped_data());
    memory diff_src(r.data, Engine(), gz->untyped_data());
    r.prim.execute(Stream(), {{DNNL_ARG_DST, dst}, {DNNL_ARG_DIFF_DST, diff_dst}, {DNNL_ARG_DIFF_SRC, diff_src}});
    RunBwdWeights(args, x.untyped_data(), gz->untyped_data(), dw->untyped_data(), db->untyped_data());
  });
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxdrive_onednn_conv_fwd, ConvFwd,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Attr<int64_t>("stride")
                                  .Attr<int64_t>("relu"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxdrive_onednn_conv_bwd_data, ConvBwdData,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Attr<int64_t>("stride"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxdrive_onednn_conv_bwd_weights, ConvBwdWeights,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<int64_t>("stride"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(jaxdrive_onednn_conv_relu_bwd_weights, ConvReluBwdWeights,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Attr<int64_t>("stride"));

// "" when oneDNN can make its CPU engine here, else why not (the loader calls it once: a build
// whose CPU engine needs a runtime that is missing then reports itself unavailable).
extern "C" const char* jaxdrive_onednn_check() {
  static const std::string result = [] {
    try {
      std::lock_guard<std::mutex> lock(Lock());
      Engine();
      Stream();
      return std::string();
    } catch (const std::exception& e) {
      return std::string("oneDNN cannot make its CPU engine: ") + e.what();
    }
  }();
  return result.c_str();
}

// The oneDNN version this library runs with, "major.minor.patch" (for the loader's report).
extern "C" const char* jaxdrive_onednn_version() {
  static const std::string version = [] {
    const dnnl_version_t* v = dnnl_version();
    return std::to_string(v->major) + "." + std::to_string(v->minor) + "." + std::to_string(v->patch);
  }();
  return version.c_str();
}
