"""The project's Warp kernels, one family per file, each behind typed public launchers.

Every kernel module sets ``enable_backward=False``: nothing differentiates through these kernels
(the learning is torch's), and the adjoints Warp would otherwise generate dominated the cold-cache
compile: kernels/hfield_contacts.py took 77.2 s to compile for sm_90 with NVRTC with its backward
kernels and 7.7 s without, all the project's kernel modules 131.0 s against 17.0 s (NOTES.md).
"""
