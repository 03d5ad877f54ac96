"""A clock the test moves by hand, for code that takes ``clock`` and ``sleep`` callables."""


class FakeClock:
    """Time [s] that stands still until the test (or the code under test) moves it.

    ``clock()`` reads it; ``clock.sleep(dt)`` and ``clock.advance(dt)`` move it by
    ``dt`` [s] at once.
    """

    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        """Move the time on by ``dt`` [s] (as a sleep would, without waiting)."""
        self.t += dt

    advance = sleep
