"""dany: a live partner dancer (DanY, "Dance with You", ACM MM 2023, as a causal streaming engine).

The package is this repository's root: `dany.engine` (the model and everything offline),
`dany.live` (OSC, audio, the command line) and `dany.viewer` (the moderngl viewer).
"""

__version__ = "0.2.0"
