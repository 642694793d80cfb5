"""Stand-ins for Ctrl-C: a progress bar that presses it, and children that can receive it."""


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


#: The first line of a child script that must see Ctrl-C: SIGINT as an interactive shell
#: starts a command. (pytest-xdist workers ignore SIGINT, an ignored signal stays ignored
#: across exec, and `npbrs.signals` respects that; a ``preexec_fn`` would make subprocess
#: fork a multithreaded JAX process.)
FROM_A_TERMINAL = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
