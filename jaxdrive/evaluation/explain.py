"""Attention explanations in the style of the paper's Figure 5.

For a frame and a command, the attention map holds at each pixel the sum of
alpha_i over the boxes that cover it. One scene is shown under all four
commands side by side (follow, left, right, straight in green, red, cyan,
yellow), the map overlaid on the frame.

  python -m jaxdrive.evaluation.explain --workdir=DIR --image=frame.png
  python -m jaxdrive.evaluation.explain --workdir=DIR --h5=data_00000.h5 --frames=0,50,100
"""

from pathlib import Path

import numpy as np
from PIL import Image, ImageColor, ImageDraw

from jaxdrive import commands as commands_lib
from jaxdrive.data import corl2017
from jaxdrive.models import driving_model, roi


def attention_map(alpha, boxes_image, image_hw):
    """alpha [..., R] -> float32 [..., H, W]: per pixel, the sum of alpha over covering boxes."""
    cover = roi.box_coverage(boxes_image, image_hw).astype(np.float32)
    return np.einsum("...r,rhw->...hw", np.asarray(alpha, np.float32), cover)


def overlay(frame, amap, colour, strength=0.75):
    """uint8 frame [h, w, 3] and map [H, W] -> uint8 [H, W, 3]: the map tinted over the frame."""
    height, width = amap.shape
    base = np.asarray(Image.fromarray(frame).resize((width, height), Image.BILINEAR), np.float32)
    weight = (amap / max(float(amap.max()), 1e-12))[..., None] * strength
    tint = np.asarray(ImageColor.getrgb(colour), np.float32)
    return (base * (1 - weight) + tint * weight).clip(0, 255).astype(np.uint8)


def figure5(frames, attention_all, steer_all, boxes_image, image_hw, scale=0.5):
    """A PIL image: one row per frame, one column per command, steer printed in each panel.

    frames uint8 [N, h, w, 3]; attention_all [N, heads, R]; steer_all [N, heads].
    """
    maps = attention_map(attention_all, boxes_image, image_hw)  # [N, heads, H, W]
    ph, pw = int(image_hw[0] * scale), int(image_hw[1] * scale)
    title = 18
    canvas = Image.new("RGB", (pw * commands_lib.NUM_HEADS, title + ph * len(frames)), "white")
    draw = ImageDraw.Draw(canvas)
    for h, (name, colour) in enumerate(zip(commands_lib.HEAD_NAMES, commands_lib.HEAD_COLOURS, strict=False)):
        draw.text(
            (h * pw + 4, 3), name, fill=ImageColor.getrgb(colour) if colour != "yellow" else (160, 140, 0)
        )
        for n, frame in enumerate(frames):
            panel = Image.fromarray(overlay(frame, maps[n, h], colour)).resize((pw, ph), Image.BILINEAR)
            canvas.paste(panel, (h * pw, title + n * ph))
            draw.text((h * pw + 4, title + n * ph + 3), f"steer {float(steer_all[n, h]):+.2f}", fill="white")
    return canvas


def explain_frames(predictor, params, frames):
    """All heads' attention and steer of a `models.Predictor` on uint8 frames [N, 88, 200, 3]."""
    if predictor.spec.variant == "no_attention":
        raise ValueError("the 'no_attention' variant has no attention to explain")
    commands = np.full((len(frames),), commands_lib.HEAD_TO_COMMAND[0], np.int32)
    speed = driving_model.explain_speed(predictor.spec, len(frames))
    out = predictor(params, np.asarray(frames), commands, speed=None if speed is None else np.asarray(speed))
    return np.asarray(out["attention_all"]), np.asarray(out["steer_all"])


def write_explanations(predictor, params, frames, out_dir, name="figure5"):
    """Writes {name}.png (Figure 5 grid) and {name}.npz (raw alpha and steer per head)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    attention_all, steer_all = explain_frames(predictor, params, frames)
    spec = predictor.spec
    figure5(frames, attention_all, steer_all, spec.boxes_image, spec.image_hw).save(out_dir / f"{name}.png")
    np.savez_compressed(
        out_dir / f"{name}.npz",
        attention_all=attention_all,
        steer_all=steer_all,
        boxes_image=spec.boxes_image,
        head_names=np.asarray(commands_lib.HEAD_NAMES),
    )
    return out_dir / f"{name}.png"


GIF_WIDTH = 400  # px: wide enough to read the boxes


def episode_gif(path, frames, attention, commands, steers, boxes_image, image_hw, width=GIF_WIDTH, fps=10):
    """An animated GIF of a drive: the selected head's attention, its top box, command and steer per frame.

    frames uint8 [T, h, w, 3]; attention [T, R]; commands [T] codes; steers
    [T]. Each picture is `width` px wide, the top box outlined in the head's colour.
    """
    heads = np.asarray([commands_lib.COMMAND_TO_HEAD.get(int(c), 0) for c in commands])
    maps = attention_map(attention, boxes_image, image_hw)
    size = (int(width), int(round(width * image_hw[0] / image_hw[1])))
    to_gif = np.asarray([size[0] / image_hw[1], size[1] / image_hw[0]] * 2)
    top = np.asarray(boxes_image, np.float64)[np.argmax(np.asarray(attention), -1)] * to_gif
    pictures = []
    for t in range(len(frames)):
        colour = commands_lib.HEAD_COLOURS[heads[t]]
        img = Image.fromarray(overlay(frames[t], maps[t], colour)).resize(size, Image.BILINEAR)
        draw = ImageDraw.Draw(img)
        draw.rectangle([float(v) for v in top[t]], outline=colour, width=2)
        draw.text((4, 3), f"{commands_lib.HEAD_NAMES[heads[t]]}  steer {float(steers[t]):+.2f}", fill="white")
        pictures.append(img)
    pictures[0].save(path, save_all=True, append_images=pictures[1:], duration=int(1000 / fps), loop=0)
    return path


def load_image_as_frame(path):
    """Any image file -> uint8 [88, 200, 3], resized as the CoRL2017 frames are."""
    try:
        img = Image.open(path).convert("RGB")
    except OSError as e:
        raise ValueError(f"{path}: not a readable image ({e})") from e
    h, w, _ = corl2017.FRAME_SHAPE
    return np.asarray(img.resize((w, h), Image.BILINEAR), np.uint8)


def main(argv):
    from absl import app, flags

    from jaxdrive.evaluation import restore

    f = flags.FLAGS
    if not f.image and not f.h5:
        raise app.UsageError("give --image=FILE (any picture) or --h5=FILE (a CoRL2017 file) to explain")
    frames = [load_image_as_frame(image) for image in f.image]
    config, predictor, params, step = restore.load_model(f.workdir, f.checkpoint)
    del config
    if f.h5:
        rgb, _ = corl2017.read_file(f.h5)
        idx = [int(i) for i in f.frames] if f.frames else list(range(0, len(rgb), max(1, len(rgb) // 4)))[:4]
        frames += [rgb[i] for i in idx]
    out_dir = Path(f.out or Path(f.workdir) / "explanations")
    path = write_explanations(predictor, params, np.stack(frames), out_dir, name=f"explain_step{step}")
    print(f"Wrote {path} and {path.with_suffix('.npz')}")


if __name__ == "__main__":
    from absl import flags

    from jaxdrive import errors

    flags.DEFINE_string("workdir", None, "Training work directory.", required=True)
    flags.DEFINE_integer("checkpoint", None, "Step (default: the latest).")
    flags.DEFINE_multi_string("image", [], "Image file(s) to explain.")
    flags.DEFINE_string("h5", None, "A CoRL2017 HDF5 file whose frames to explain.")
    flags.DEFINE_list("frames", [], "Frame indices in --h5 (default: four spread over the file).")
    flags.DEFINE_string("out", None, "Output folder (default: WORKDIR/explanations).")
    errors.run(main)
