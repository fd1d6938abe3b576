"""Image I/O: EXR holds linear radiance, PNG holds sRGB-encoded 8-bit. Every write is atomic (a
temporary file in the destination folder, then ``os.replace``), so a killed run never leaves a
truncated image behind."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ._errors import JaxrayError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path next to ``path``; move it into place only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make results private
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.nan_to_num(x, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def write_image(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write (H, W, 3) linear radiance as ``.exr`` (float32) or ``.png`` (sRGB, 8 bit)."""
    path = Path(path)
    image = np.asarray(image, np.float32)
    if image.ndim != 3 or image.shape[2] != 3:
        raise JaxrayError(f"{path}: expected an (H, W, 3) image, got shape {image.shape}")
    suffix = path.suffix.lower()
    with atomic_path(path) as tmp:
        if suffix == ".exr":
            import OpenEXR

            header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            with OpenEXR.File(header, {"RGB": np.ascontiguousarray(image)}) as f:
                f.write(str(tmp))
        elif suffix == ".png":
            from PIL import Image  # (matplotlib's imsave wraps it; importing matplotlib takes ~1 s)

            rgb8 = np.round(linear_to_srgb(image) * 255.0).astype(np.uint8)
            Image.fromarray(rgb8, "RGB").save(tmp, format="PNG")
        else:
            raise JaxrayError(f"{path}: unknown image format {suffix!r}; expected .exr or .png")
    return path


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as (H, W, 3) float32 linear radiance (PNG is decoded from sRGB)."""
    path = Path(path)
    if not path.is_file():
        raise JaxrayError(f"{path}: image file not found")
    suffix = path.suffix.lower()
    if suffix == ".exr":
        import OpenEXR

        try:
            with OpenEXR.File(str(path)) as f:
                channels = f.channels()
                if "RGB" in channels:
                    img = channels["RGB"].pixels
                elif "RGBA" in channels:
                    img = channels["RGBA"].pixels[..., :3]
                else:
                    raise JaxrayError(
                        f"{path}: EXR has channels {sorted(channels)}; expected R, G and B"
                    )
        except JaxrayError:
            raise
        except Exception as e:  # noqa: BLE001 (the OpenEXR bindings raise bare RuntimeErrors)
            raise JaxrayError(f"{path}: cannot read EXR ({e})") from None
        return np.asarray(img, np.float32)
    if suffix == ".png":
        import matplotlib.image

        img = matplotlib.image.imread(path)[..., :3]
        return srgb_to_linear(np.asarray(img, np.float32)).astype(np.float32)
    raise JaxrayError(f"{path}: unknown image format {suffix!r}; expected .exr or .png")


def write_json(path: str | os.PathLike, obj) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")
    return path


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
