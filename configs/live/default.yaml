# The live pipeline (voke live --config configs/live/default.yaml); these are the defaults of
# voke.config.LiveConfig, every field (tests/test_hardening.py checks that they agree).
queue_size: 2            # frame pairs waiting in front of each stage; full queues drop the oldest
max_pair_skew_s: 0.010   # largest capture-stamp difference in a pair, seconds (free-running cameras: >= half a frame period)
camera_timeout_s: 2.0    # a camera silent this long has stopped (error, or reopened with reconnect)
reconnect: false         # reopen a stopped camera instead of ending with an error
backend: auto            # auto | compiled | compiled-w8 | torch | torch-int8 | torchscript | onnx | onnx-int8; auto times them at start (voke bench compares them)
backend_tolerance_mm: 0.1  # auto keeps only back-ends whose key points lie this close to fp32's (millimetres)
threads: 2               # intra-op threads of the back-end
refine: none             # none | silhouette: refine each estimate on its masks with the cameras' measured poses
refine_max_residual_px: 3.0  # a refined estimate is doubtful when a camera's fit residual exceeds this (pixels) ...
refine_min_matched: 0.6  # ... or when a camera's share of outline points that found the mask's edge falls below this
