# The paper's comparisons over the three sample sessions (docs/outputs.md, "Sweeps"):
#   msotool batch sample_logs/sweep.yaml -o out/sweep
# Each list item is a grid of its own, the other settings at their defaults (MSO, DSCT, a window sent
# every 1 s, every MLIF layer on); a point two grids share (the defaults) is run once per session.
recordings: [office3, office5, building7]
settings: {}
grid:
  - method: [mso, kipm, uipm]                   # MSO against KIPM and UIPM (the paper's Tables 3-5)
  - merging.layers.connectivity: [true, false]  # each MLIF layer switched off in turn (Table 7)
  - merging.layers.path_clearing: [true, false]
  - merging.layers.voting: [true, false]
  - merging.layers.smoothing: [true, false]
  - transmission.period_s: [0.5, 1.0, 2.0]      # how often explorers send their window (< the 3 s heartbeat)
  - transmission.topology: [dsct, static, ideal]  # DSCT against a fixed master and a perfect network
baseline:                                       # every point is paired, per session, against these
  method: kipm
  merging.layers.connectivity: true
  merging.layers.path_clearing: true
  merging.layers.voting: true
  merging.layers.smoothing: true
  transmission.period_s: 1.0
  transmission.topology: dsct
