"""CLI sub-commands. Each module here defines ``register(subparsers)``, adding its parser
with ``set_defaults(func=...)``; ``qp_cobot.cli`` discovers them (no edit of cli.py)."""
