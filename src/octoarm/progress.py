"""Progress bars: tqdm's, with the final state drawn once.

tqdm draws a bar on an update once its minimum interval has passed, and
:meth:`tqdm.close` draws the final state again (with the overall rate): the
last update and the close both wrote the 100% line, so a log, a pipe or a
captured stream got the end of every bar twice. :class:`ProgressBar` leaves
the final drawing to :meth:`~tqdm.close` alone.
"""

from __future__ import annotations

from tqdm.auto import tqdm

#: Relative slack for a float total (sim-s summed chunk by chunk) to count as reached.
_END_SLACK = 1e-9


class ProgressBar(tqdm):
    """:class:`tqdm.auto.tqdm` whose last update (reaching ``total``) draws nothing: the
    close draws the end, once. Use it as tqdm (a context manager, or close it in ``finally``)."""

    def update(self, n: float = 1):
        if self.disable or self.total is None or self.n + n < self.total * (1 - _END_SLACK):
            return super().update(n)
        self.n += n
        now = self._time()
        if now >= self.start_t + self.delay:  # the update would have drawn it: close does
            self.last_print_t = max(self.last_print_t, self.start_t + self.delay)
        return None


__all__ = ["ProgressBar"]
