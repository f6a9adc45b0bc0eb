"""Plain types and utilities every layer may use: errors and their stable codes, unit parsing, atomic
file writes, progress display, worker-process isolation and the crash supervisor, the headless GL
context, the Mesh type.
Imports nothing else of cdrf_bake.
"""
