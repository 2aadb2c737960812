"""One module per `fineseek` subcommand. Each exposes ``register(subparsers)``, which adds its
parser and sets ``func`` to a callable ``(args) -> int`` (the exit code). Modules here must
import heavy packages (numpy, scipy, cvxpy, numba, python-can) inside ``func``, never at import
time, so that ``fineseek --help`` starts fast."""
