"""The single source of the version (pyproject reads it); a literal, because looking it up with
importlib.metadata costs 40 ms on every command."""

__version__ = "0.2.3"

#: How the noise's normals are made from its PCG64 words (ffopt.simulation.noise): stored with
#: every result and part of a sweep's key, so that shards made by another generator are never
#: taken into a sweep.  "ziggurat-256-1x64" (ffopt 0.1: 256 layers, one normal per word,
#: 53-bit uniforms) became "ziggurat-512-2x32" (0.2: 512 layers, two normals per word, 23-bit
#: uniforms on the fast path); every noisy result changed with it.
NORMALS = "ziggurat-512-2x32"
