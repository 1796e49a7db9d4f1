"""The pure KnOTS core: numpy and OpenCV only, no web imports.

Geometry, optics, pairing, preprocessing, transfer, metrics, bundle I/O, native sonar
formats and the simulator live here. The CLI, the server and the jobs call into it.
"""
