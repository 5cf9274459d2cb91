"""vocalgrid.workflows: file-level runners (label a video file, reconstruct, calibrate a folder of views,
evaluate a benchmark, the demo chain) and the reports and pictures they make. No argparse, no printing."""
