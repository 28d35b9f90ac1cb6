"""Video files from pictures: an animated GIF with a fixed palette, written one frame at
a time (only the changed box of each), so memory does not grow with the number of
frames; an MP4 (H.264) through the ffmpeg binary of ``imageio-ffmpeg``.

May import: nothing of rgx.
"""

from __future__ import annotations

import contextlib
import subprocess
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import numpy.typing as npt
from PIL import Image

U8 = npt.NDArray[np.uint8]


class _Quantizer:
    """RGB pictures to palette indices through a table of all 2**24 colours: a palette
    colour maps to itself, any other to the palette colour nearest to the centre of its
    16 x 16 x 16 box. (Pillow's own mapping is approximate: it turns exact map colours into
    neighbouring palette entries.)"""

    def __init__(self, palette: U8) -> None:
        self.palette = palette
        n, step = 16, 16  # boxes per channel, box size
        centres = np.arange(n, dtype=np.float32) * step + step / 2
        box = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), -1).reshape(-1, 3)
        pal = palette.astype(np.float32)
        d = np.zeros((len(box), len(pal)), np.float32)
        for k in range(3):
            d += (box[:, k, None] - pal[None, :, k]) ** 2
        coarse = d.argmin(axis=1).astype(np.uint8).reshape(n, n, n)
        table = np.broadcast_to(
            coarse[:, None, :, None, :, None], (n, step, n, step, n, step)
        ).reshape(-1)
        keys = self._keys(palette[None, :, :])[0]
        # Entries that repeat a colour (the zero padding) must not shadow the first one.
        table[keys[::-1]] = np.arange(len(keys), dtype=np.uint8)[::-1]
        self.table = table
        self.flat_palette = palette.reshape(-1).tolist()

    @staticmethod
    def _keys(rgb: U8) -> npt.NDArray[np.uint32]:
        c = rgb.astype(np.uint32)
        keys = (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
        return keys.astype(np.uint32, copy=False)

    def __call__(self, img: Image.Image) -> tuple[Image.Image, U8]:
        """The picture in the palette, and its indices (rows, columns)."""
        idx = self.table[self._keys(np.asarray(img.convert("RGB")))]
        out = Image.fromarray(idx, mode="P")
        out.putpalette(self.flat_palette)
        return out, idx


def write_gif(frames: Iterable[Image.Image], path: Path, fps: float, palette: U8) -> None:
    """An animated GIF, one frame at a time (memory does not grow with the frames): the
    fixed palette as the global colour table, and per frame only the box that changed
    (disposal 1 keeps the rest of the previous frame)."""
    from PIL import GifImagePlugin

    quantize = _Quantizer(palette)
    params = {"duration": max(10, round(1000.0 / fps)), "disposal": 1}
    prev: U8 | None = None
    with path.open("wb") as fp:
        for img in frames:
            pic, idx = quantize(img)
            box = (0, 0, pic.width, pic.height)
            if prev is None:
                header, _ = GifImagePlugin.getheader(pic, info={"loop": 0})
                fp.write(b"".join(header))
            else:
                changed = idx != prev
                rows = np.flatnonzero(changed.any(axis=1))
                cols = np.flatnonzero(changed.any(axis=0))
                if rows.size:
                    box = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
                else:
                    box = (0, 0, 1, 1)  # unchanged: a one-pixel frame keeps the timing
            part = pic if box == (0, 0, pic.width, pic.height) else pic.crop(box)
            for chunk in GifImagePlugin.getdata(part, offset=box[:2], **params):
                fp.write(chunk)
            prev = idx
        if prev is None:
            raise ValueError("no frame to write")
        fp.write(b";")  # trailer


def ffmpeg_exe() -> str:
    """The ffmpeg binary of ``imageio-ffmpeg``; RuntimeError (what to do) without one."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise RuntimeError(
            "writing .mp4 needs imageio-ffmpeg: pip install 'rgx[video]' (or render a .gif)"
        ) from None
    try:
        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except Exception as exc:
        raise RuntimeError(f"no ffmpeg binary for .mp4 ({exc}); render a .gif instead") from None


def write_mp4(
    frames: Iterable[Image.Image], path: Path, fps: float, ffmpeg: str
) -> tuple[int, int]:
    """H.264 through ``ffmpeg``, frames padded to even sizes; returns that size."""
    it = iter(frames)
    first = next(it, None)
    if first is None:
        raise ValueError("no frame to write")
    w, h = first.size
    pw, ph = w + w % 2, h + h % 2
    cmd = [
        ffmpeg,
        "-hide_banner",
        "-loglevel",
        "error",
        "-y",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        "-s",
        f"{pw}x{ph}",
        "-framerate",
        f"{fps:g}",
        "-i",
        "-",
        "-c:v",
        "libx264",
        "-preset",
        "veryfast",
        "-crf",
        "20",
        "-pix_fmt",
        "yuv420p",
        "-movflags",
        "+faststart",
        "-f",
        "mp4",
        str(path),
    ]
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=err)
        assert proc.stdin is not None
        try:
            img: Image.Image | None = first
            while img is not None:
                arr = np.asarray(img)
                if (pw, ph) != (w, h):
                    arr = np.pad(arr, ((0, ph - h), (0, pw - w), (0, 0)), mode="edge")
                try:
                    proc.stdin.write(arr.tobytes())
                except BrokenPipeError:
                    break
                img = next(it, None)
            with contextlib.suppress(BrokenPipeError):  # ffmpeg gone: its status says why
                proc.stdin.close()
            rc = proc.wait()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        if rc != 0:
            err.seek(0)
            lines = err.read().decode(errors="replace").strip().splitlines()
            raise RuntimeError(f"ffmpeg failed (exit {rc}): {lines[-1] if lines else '?'}")
    return (pw, ph)
