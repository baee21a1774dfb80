"""A live map in the browser (viser): Gaussians, occupied voxels, frontiers, cameras, candidate
views, the chosen path and the fruit clusters with their volumes.

``scene`` and ``snapshot`` turn map state into arrays (no browser needed); ``run_folder`` reads a
finished run; ``server`` draws snapshots with viser (the optional ``view`` extra); ``observer``
hooks the viewer into a running mission; ``commands`` is what the command line calls.
"""
