"""A stand-in progress bar that presses Ctrl-C: for the tests of interrupted NPBRS runs."""


class InterruptAt:
    """A progress bar that raises KeyboardInterrupt (as Ctrl-C would) at its n-th update."""

    def __init__(self, n):
        self.n, self.total = n, 0

    def update(self, _):
        self.n -= 1
        if self.n == 0:
            raise KeyboardInterrupt

    def refresh(self):
        pass

    def close(self):
        pass
