"""Speed of the paper's model: train step and inference, JAX against the PyTorch reference.

Both frameworks get the same batch (paper resolution, batch 64 by default),
the same parameters (copied from JAX into PyTorch) and the same work: an
inference pass (steer and attention), or a training step (forward, MSE through
the command's head, backward, Adam). They are timed alternately
(`timing.interleaved`), so load from other users of the machine hits both;
the ratios are medians over rounds. PyTorch runs in a process of its own
(`TorchProcess`), as a user runs it: in one process the two frameworks'
thread pools (two OpenMP runtimes and XLA's) spin on the same two cores after
each other's work, which measured here slowed JAX's oneDNN train step from
43.7 to 32.5 images/s and PyTorch's from 35.9 to 29.0 (264 x 600, batch 64).
On Linux two PyTorch peers run, with and without glibc's 2 MiB pages (the
Makefile starts JAX with them), and JAX is compared with the faster of the two.
"""

import functools
import os
import time

import numpy as np

from benchmarks import timing


def model_flops(spec):
    """Analytic FLOPs (2 per multiply-add) of one image: forward, and a training step.

    The training step is forward + backward (input and weight gradients,
    2x forward), less the first conv's input gradient, which nobody needs.
    """
    from jaxdrive import commands as commands_lib
    from jaxdrive.models import backbone

    h, w = spec.image_hw
    c = 3
    convs = []
    sizes_hw = backbone.layer_output_hw((h, w))
    for (kernel, _, out), (ho, wo) in zip(backbone.LAYERS, sizes_hw, strict=True):
        convs.append(2 * ho * wo * out * kernel * kernel * c)
        c = out
    heads = commands_lib.NUM_HEADS
    r, f = spec.num_regions, spec.region_features
    dense = 2 * heads * r * f * r  # joint attention logits
    dense += 2 * heads * r * f  # weighted sum of regions
    sizes = (f, *spec.head_sizes, 1)
    dense += sum(2 * heads * a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    forward = sum(convs) + dense
    return {
        "forward": forward,
        "train": 3 * forward - convs[0],
        "conv_forward": convs,
        "dense_forward": dense,
    }


TRAIN_KEYS = ("frames", "command", "steer", "look", "has_look")  # what a train step reads of a batch


def make_batch(spec, batch_size, seed=0):
    """Random inputs; a look map per frame, so an experiment with the look loss (`default`) runs
    its whole step."""
    from jaxdrive import look_codes

    rng = np.random.default_rng(seed)
    return {
        "images": rng.random((batch_size, *spec.image_hw, 3), dtype=np.float32),
        "command": rng.choice(np.asarray([2, 3, 4, 5]), batch_size).astype(np.int32),
        "steer": rng.uniform(-1, 1, batch_size).astype(np.float32),
        "frames": rng.integers(0, 256, (batch_size, 88, 200, 3), dtype=np.uint8),
        "look": rng.integers(0, len(look_codes.CODES), (batch_size, *look_codes.SHAPE), dtype=np.uint8),
        "has_look": np.ones(batch_size, bool),
    }


class JaxModel:
    """Compiled inference and training step of the JAX model, with their compile times."""

    def __init__(self, config, batch):
        import jax
        import jax.numpy as jnp
        import optax

        from jaxdrive import losses, models, train, train_state

        self.config = config
        predictor, params = models.create(config, jax.random.PRNGKey(config.seed))
        self.spec, self.params = predictor.spec, params
        raw = predictor.apply  # the model alone, on images already at its input size
        # The schedule's whole length (a warm-up schedule needs more than one step); Adam's cost is the same.
        total_steps = max(int(config.num_train_steps), 1)
        tx = train_state.create_optimizer(config, total_steps)
        self.images = jnp.asarray(batch["images"])
        self.command = jnp.asarray(batch["command"])
        self.steer = jnp.asarray(batch["steer"])
        self.compile_s = {}

        def infer(params, images, command):
            return raw(params, images, command)

        def step(state, images, command, steer):
            params, opt_state = state

            def loss_fn(p):
                return losses.steer_loss(raw(p, images, command), steer)

            loss, grads = jax.value_and_grad(loss_fn)(params)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        self.infer = self._compile("infer", jax.jit(infer), params, self.images, self.command)
        self.state = (jax.tree.map(jnp.copy, params), tx.init(params))
        self.step = self._compile(
            "train", jax.jit(step, donate_argnums=(0,)), self.state, self.images, self.command,
            self.steer,
        )  # fmt: skip

        # The project's own train_step: stored frames in, upsampled to 264 x 600 inside.
        tstate = train_state.create_train_state(config, jax.random.PRNGKey(config.seed), total_steps)
        self.tstate = tstate
        self.frames_batch = {k: jnp.asarray(batch[k]) for k in TRAIN_KEYS}
        self.key = jax.random.PRNGKey(1)
        self.train_step = self._compile(
            "train_step_frames",
            jax.jit(functools.partial(train.train_step, config), donate_argnums=(0,)),
            tstate, self.frames_batch, self.key,
        )  # fmt: skip

    def _compile(self, name, jitted, *args):
        t0 = time.perf_counter()
        compiled = jitted.lower(*args).compile()
        self.compile_s[name] = time.perf_counter() - t0
        return compiled

    def run_infer(self):
        return timing.block(self.infer(self.params, self.images, self.command))

    def run_train(self):
        self.state, loss = self.step(self.state, self.images, self.command, self.steer)
        return timing.block(loss)

    def run_train_step(self):
        self.tstate, metrics = self.train_step(self.tstate, self.frames_batch, self.key)
        return timing.block(metrics["loss"])


class TorchModel:
    """The PyTorch reference on the same batch and parameters."""

    def __init__(self, spec, params, batch, learning_rate, device="cpu"):
        import torch

        from benchmarks import torch_reference

        self.torch = torch
        self.device = device
        model = torch_reference.DrivingModel(spec)
        # channels_last (NHWC) is what oneDNN's convolutions run fastest: x1.6-1.8 over NCHW here.
        model = torch_reference.load_jax_params(model, params).to(device)
        self.model = model.to(memory_format=torch.channels_last)
        images = torch.from_numpy(batch["images"]).permute(0, 3, 1, 2).to(device)
        self.images = images.contiguous(memory_format=torch.channels_last)
        self.command = torch.from_numpy(batch["command"]).long().to(device)
        self.steer = torch.from_numpy(batch["steer"]).to(device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=learning_rate)
        self.compile_s = {}
        t0 = time.perf_counter()
        self.initial_steer = self.run_infer()[0].cpu().numpy()  # before any Adam step
        self.compile_s["infer_first_call"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.run_train()
        self.compile_s["train_first_call"] = time.perf_counter() - t0

    def _sync(self):
        if self.device != "cpu":
            self.torch.cuda.synchronize()

    def run_infer(self):
        with self.torch.inference_mode():
            out = self.model(self.images, self.command)
        self._sync()
        return out

    def run_train(self):
        self.opt.zero_grad(set_to_none=True)
        steer, _ = self.model(self.images, self.command)
        loss = ((steer - self.steer) ** 2).mean()
        loss.backward()
        self.opt.step()
        self._sync()
        return loss


class TorchProcess:
    """`TorchModel` in a child process (spawned), driven call by call over a pipe.

    run_infer() / run_train() block until the child's call is done, so the
    parent times them as it times JAX's; while one side runs, the other waits
    on the pipe with its threads asleep.
    """

    def __init__(self, spec, params, batch, learning_rate, device="cpu", glibc_tunables=None):
        """glibc_tunables: the child's GLIBC_TUNABLES (None: this process's own)."""
        import multiprocessing

        import jax

        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        params = jax.tree.map(np.asarray, params)
        self._proc = ctx.Process(
            target=_torch_worker, args=(child, spec, params, batch, learning_rate, device), daemon=True
        )
        own = os.environ.get("GLIBC_TUNABLES")
        self.glibc_tunables = (own or "") if glibc_tunables is None else glibc_tunables
        os.environ["GLIBC_TUNABLES"] = self.glibc_tunables  # the spawned interpreter starts with it
        try:
            self._proc.start()
        finally:
            if own is None:
                del os.environ["GLIBC_TUNABLES"]
            else:
                os.environ["GLIBC_TUNABLES"] = own
        child.close()
        info = self._receive()
        self.compile_s, self.initial_steer = info["compile_s"], info["initial_steer"]
        self.version, self.threads = info["version"], info["threads"]

    def _receive(self):
        while not self._conn.poll(1.0):
            if not self._proc.is_alive():
                raise RuntimeError(f"the PyTorch reference process died (exit code {self._proc.exitcode})")
        reply = self._conn.recv()
        if isinstance(reply, BaseException):
            raise RuntimeError(f"the PyTorch reference process failed: {reply!r}") from reply
        return reply

    def _call(self, what):
        self._conn.send(what)
        return self._receive()

    def run_infer(self):
        return self._call("infer")

    def run_train(self):
        return self._call("train")

    def close(self):
        if self._proc.is_alive():
            self._conn.send("stop")
            self._proc.join(timeout=30)


def torch_page_settings():
    """[(label, GLIBC_TUNABLES)] of the PyTorch peers: on Linux one with glibc's 2 MiB pages
    (as the Makefile starts JAX) and one with 4 KiB pages, each with the user's other tunables,
    so that JAX meets PyTorch's faster setting; elsewhere one peer, as this process runs."""
    import sys

    from jaxdrive import runtime

    if not sys.platform.startswith("linux"):
        return [("torch_float32", None)]
    return [
        ("torch_float32", runtime.glibc_tunables(huge_pages_on=True)),
        ("torch_float32_4k_pages", runtime.glibc_tunables(huge_pages_on=False)),
    ]


def _torch_worker(conn, spec, params, batch, learning_rate, device):
    try:
        model = TorchModel(spec, params, batch, learning_rate, device)
        conn.send({
            "compile_s": model.compile_s,
            "initial_steer": model.initial_steer,
            "version": model.torch.__version__,
            "threads": model.torch.get_num_threads(),
        })  # fmt: skip
        calls = {"infer": model.run_infer, "train": model.run_train}
        while (what := conn.recv()) != "stop":
            calls[what]()
            conn.send(None)
    except Exception as e:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(e)


def _torch_device():
    import jax
    import torch

    if jax.default_backend() == "gpu" and torch.cuda.is_available():
        return "cuda"
    return "cpu"


def agreement(jax_model, torch_model):
    """Max |steer| difference between the two frameworks on the bench batch (same params)."""
    jax_steer = np.asarray(jax_model.run_infer()["steer"])
    return float(np.max(np.abs(jax_steer - torch_model.initial_steer)))


def bf16_effect(config, batch):
    """How far bfloat16 compute moves the outputs and gradients from float32 (same params)."""
    import jax
    import jax.numpy as jnp

    from jaxdrive import losses, models

    out = {}
    results = {}
    for dtype in ("float32", "bfloat16"):
        c = config.copy_and_resolve_references()
        c.model.compute_dtype = dtype
        predictor, params = models.create(c, jax.random.PRNGKey(c.seed))
        images, command = jnp.asarray(batch["images"]), jnp.asarray(batch["command"])

        def loss_fn(p, apply=predictor.apply, images=images, command=command):
            o = apply(p, images, command)
            return losses.steer_loss(o, jnp.asarray(batch["steer"])), o

        (loss, o), grads = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))(params)
        results[dtype] = (np.asarray(o["steer"]), np.asarray(o["attention"]), float(loss), grads)
    s32, a32, l32, g32 = results["float32"]
    s16, a16, l16, g16 = results["bfloat16"]
    v32 = np.concatenate([np.ravel(x) for x in jax.tree.leaves(g32)])
    v16 = np.concatenate([np.ravel(x) for x in jax.tree.leaves(g16)])
    out["steer_max_abs_diff"] = float(np.max(np.abs(s16 - s32)))
    out["steer_rms_fp32"] = float(np.sqrt(np.mean(s32**2)))
    out["attention_max_abs_diff"] = float(np.max(np.abs(a16 - a32)))
    out["loss_fp32"], out["loss_bf16"] = l32, l16
    out["grad_cosine"] = float(v16 @ v32 / (np.linalg.norm(v16) * np.linalg.norm(v32)))
    return out


def run(config, batch_size=64, rounds=5, steps_per_round=2, with_torch=True, bf16=True):
    """Times JAX (float32 with the config's conv_impl, bfloat16 if asked, and the oneDNN
    convolutions 'onednn' and, with bf16, 'onednn_bf16' where built) and PyTorch; returns a
    dict of results."""
    import jax

    config = config.copy_and_resolve_references()
    config.batch_size = batch_size
    config.model.compute_dtype = "float32"
    batch = make_batch(_spec(config), batch_size)
    result = {"batch_size": batch_size, "image_hw": list(config.model.image_hw)}

    jax_fp32 = JaxModel(config, batch)
    result["flops_per_image"] = model_flops(jax_fp32.spec)
    result["compile_s"] = {"jax_float32": jax_fp32.compile_s}
    fns = {
        "jax_float32/infer": jax_fp32.run_infer,
        "jax_float32/train": jax_fp32.run_train,
        "jax_float32/train_step_frames": jax_fp32.run_train_step,
    }
    if bf16:
        c16 = config.copy_and_resolve_references()
        c16.model.compute_dtype = "bfloat16"
        jax_bf16 = JaxModel(c16, batch)
        result["compile_s"]["jax_bfloat16"] = jax_bf16.compile_s
        fns["jax_bfloat16/infer"] = jax_bf16.run_infer
        fns["jax_bfloat16/train"] = jax_bf16.run_train
    _add_onednn_models(config, batch, bf16, result, fns)
    torch_models = _add_torch_peers(config, batch, jax_fp32, result, fns) if with_torch else {}

    for fn in fns.values():  # warm-up: one more call each after compilation
        fn()
    # Alternate inference and training separately, so each pair meets the same load.
    times = {}
    for kind in ("infer", "train"):
        group = {k: v for k, v in fns.items() if k.split("/")[1].startswith(kind)}
        times.update(timing.interleaved(group, rounds, steps_per_round))
    for peer in torch_models.values():
        peer.close()
    result["timings"] = {}
    for name, secs in times.items():
        s = timing.summary(secs, batch_size)
        kind = "train" if "/train" in name else "forward"
        s["images_per_s"] = s.pop("per_s")
        s["best_images_per_s"] = s.pop("best_per_s")
        s["gflop_per_s"] = s["images_per_s"] * result["flops_per_image"][kind] / 1e9
        s["seconds"] = secs
        result["timings"][name] = s
    if with_torch:
        _compare_with_torch(result, times, torch_models, steps_per_round)
    if bf16:
        result["bf16_effect"] = bf16_effect(config, batch)
    result["jax_device"] = jax.devices()[0].device_kind
    return result


def _add_onednn_models(config, batch, bf16, result, fns):
    """The oneDNN convolutions (model.conv_impl, issue 18) beside the config's own, where built."""
    from jaxdrive.ops import onednn

    if not onednn.available():
        result["onednn"] = f"not timed: {onednn.reason()}"
        return
    # (name, conv_impl, roi_grad): 'onednn_argmax' adds the RoI pool's argmax gradient.
    variants = [("onednn", "onednn", "autodiff"), ("onednn_argmax", "onednn", "argmax")]
    variants += [("onednn_bf16", "onednn_bf16", "autodiff")] if bf16 else []
    for name, impl, roi_grad in variants:
        c = config.copy_and_resolve_references()
        c.model.conv_impl, c.model.roi_grad = impl, roi_grad
        model = JaxModel(c, batch)
        result["compile_s"][f"jax_{name}"] = model.compile_s
        fns[f"jax_{name}/infer"] = model.run_infer
        fns[f"jax_{name}/train"] = model.run_train


def _add_torch_peers(config, batch, jax_fp32, result, fns):
    """The PyTorch peers, one per page setting, in their own processes: {label: TorchProcess}."""
    device = _torch_device()
    torch_models = {}
    for label, tunables in torch_page_settings():
        peer = TorchProcess(jax_fp32.spec, jax_fp32.params, batch, config.learning_rate, device, tunables)
        torch_models[label] = peer
        result["compile_s"][label] = peer.compile_s
        fns[f"{label}/infer"] = peer.run_infer
        fns[f"{label}/train"] = peer.run_train
    first = next(iter(torch_models.values()))
    result["torch"] = {
        "version": first.version,
        "threads": first.threads,
        "process": "its own (spawned), alternated with JAX's",
        "device": device,
        "glibc_tunables": {label: peer.glibc_tunables for label, peer in torch_models.items()},
        "max_abs_steer_diff_vs_jax": max(agreement(jax_fp32, peer) for peer in torch_models.values()),
    }
    return torch_models


def _compare_with_torch(result, times, torch_models, steps_per_round):
    """Each JAX timing against the faster PyTorch peer of its kind (median images/s)."""
    reference = {
        kind: max(torch_models, key=lambda label: result["timings"][f"{label}/{kind}"]["images_per_s"])
        for kind in ("infer", "train")
    }
    result["torch"]["reference"] = reference
    result["ratio_vs_torch"] = {}
    for name in times:
        label, kind = name.split("/")
        if label.startswith("jax_") and kind in ("infer", "train"):
            result["ratio_vs_torch"][name] = timing.ratio_per_round(
                times[name], times[f"{reference[kind]}/{kind}"], steps_per_round
            )


def _spec(config):
    from jaxdrive import models

    return models.spec_from_config(config.model)


def roi_pool_op(spec, batch_size=64, calls=20):
    """Time of the RoI pool alone on a [B, 26, 68, 64] feature map: forward, forward+backward."""
    import jax
    import jax.numpy as jnp

    from jaxdrive.models import roi

    h, w = spec.feature_hw
    x = jnp.asarray(np.random.default_rng(0).random((batch_size, h, w, 64), np.float32))
    boxes = spec.boxes_feature
    fwd = jax.jit(lambda f: roi.roi_max_pool(f, boxes, spec.pool_size))

    def ms(fn):
        timing.block(fn(x))
        return timing.summary(timing.time_calls(lambda: timing.block(fn(x)), calls), 1)["median_s"] * 1e3

    out = {"forward_ms": ms(fwd)}
    for grad in roi.GRADS:  # forward + backward under each gradient rule
        loss = functools.partial(_pool_loss, boxes=boxes, pool_size=spec.pool_size, grad=grad)
        key = "forward_backward_ms" if grad == "autodiff" else f"forward_backward_{grad}_ms"
        out[key] = ms(jax.jit(jax.grad(loss)))
    return out


def _pool_loss(features, boxes, pool_size, grad):
    import jax.numpy as jnp

    from jaxdrive.models import roi

    return jnp.sum(roi.roi_max_pool(features, boxes, pool_size, grad) ** 2)
