# Severity limits of the defect worklist and the quality index (read by train_track_monitor/limits.py).
# Three levels each, strictly increasing: alert < intervention < immediate (EN 13848-5 terms:
# alert limit AL, intervention limit IL, immediate action limit IAL). Values marked `assumed: true`
# are not quoted from a standard held by the project; replace them with the infrastructure manager's.
source: >-
  Quality: EN 13848-5:2008+A1:2010, Annex C (informative), table of alert-limit ranges for the
  standard deviation of longitudinal level D1 (3-25 m) per speed class, over 200 m; the class
  boundaries are those of EN 13848-5 (80/120/160/230/300 km/h); EN 13848-6:2014+A1:2020 builds its
  quality classes on the same index. The ranges below were quoted from memory of that annex, not
  from a copy of the standard: verify against the edition in force. alert = lower end, intervention =
  upper end of the annex's range; immediate = 1.3 x the upper end (assumed: EN 13848-5 gives IAL for
  isolated defects only, none for the standard deviation).
  Isolated defects: EN 13848 starts at 3 m and does not cover rail welds, dipped joints or squats.
  Welds: EN 14587-2:2009 accepts a new flash-butt weld with no dip (0 to +0.3 mm over 1 m for
  V > 160 km/h): a 0.3 mm dip fails acceptance (alert); intervention and immediate are assumed.
  Dipped joints, squats, other: assumed engineering defaults (dip depths that raise the P2 force
  of Jenkins et al. 1974 markedly at 150 km/h; squat depths of the light/moderate/severe stages
  of Li et al. 2008, Wear 265), to be set by the infrastructure manager.
defects:                        # depth (mm, positive = dip) of an isolated defect
  weld:         {alert_mm: 0.3, intervention_mm: 0.6, immediate_mm: 1.5}
  dipped_joint: {alert_mm: 0.5, intervention_mm: 1.0, immediate_mm: 2.0, assumed: true}
  squat:        {alert_mm: 0.2, intervention_mm: 0.5, immediate_mm: 1.0, assumed: true}
  other:        {alert_mm: 0.5, intervention_mm: 1.0, immediate_mm: 2.0, assumed: true}
quality:                        # standard deviation (mm) of D1 over 200 m, one rail, per speed class
  - {max_speed_kmh: 80,  alert_mm: 2.3, intervention_mm: 3.0, immediate_mm: 3.9, assumed: true}
  - {max_speed_kmh: 120, alert_mm: 1.8, intervention_mm: 2.7, immediate_mm: 3.5, assumed: true}
  - {max_speed_kmh: 160, alert_mm: 1.4, intervention_mm: 2.4, immediate_mm: 3.1, assumed: true}
  - {max_speed_kmh: 230, alert_mm: 1.2, intervention_mm: 1.9, immediate_mm: 2.5, assumed: true}
  - {max_speed_kmh: 300, alert_mm: 1.0, intervention_mm: 1.5, immediate_mm: 2.0, assumed: true}
