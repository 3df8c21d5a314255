"""The CLI's subcommands, one module each, found by :mod:`facts.cli` at start-up.

A command module defines ``NAME`` (the subcommand), ``HELP`` (one line), ``DESCRIPTION``
(the ``--help`` text, with an example), ``add_arguments(parser)`` and ``run(args) -> int``.
Modules import heavy dependencies (torch, onnxruntime) inside ``run`` so ``facts --help``
stays fast.
"""
