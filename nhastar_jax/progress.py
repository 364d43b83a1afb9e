"""A dependency-free progress bar for long loops (stderr, redraws in place, quiet when not a TTY)."""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, desc: str = "", stream=None, every_s: float = 0.5):
        self.total, self.desc, self.n = max(1, total), desc, 0
        self.stream = stream or sys.stderr
        self.t0 = self._last = time.perf_counter()
        self.every_s = every_s
        self.tty = getattr(self.stream, "isatty", lambda: False)()

    def update(self, k: int = 1, **postfix) -> None:
        self.n += k
        now = time.perf_counter()
        if now - self._last >= self.every_s or self.n >= self.total:
            self._last = now
            self._draw(now, postfix)

    def _draw(self, now, postfix):
        frac = min(1.0, self.n / self.total)
        el = now - self.t0
        eta = el / frac - el if frac > 0 else 0.0
        bar = "#" * int(25 * frac) + "-" * (25 - int(25 * frac))
        extra = " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in postfix.items())
        line = f"{self.desc} [{bar}] {self.n}/{self.total} {el:.0f}s<{eta:.0f}s {extra}"
        if self.tty:
            self.stream.write("\r" + line)
            if self.n >= self.total:
                self.stream.write("\n")
        elif self.n >= self.total or int(frac * 10) != int((self.n - 1) / self.total * 10):
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self):
        if self.tty and self.n < self.total:
            self.stream.write("\n")
