# The nominal ballasted track (track_ballasted.yaml) with its stiffness
# changing along the line (scenario F5): a soft spot (mud spot, voided
# sleepers: 60 % of the stiffness) and a stiffer stretch (a bridge or
# transition zone: 150 %). Track stiffness measured along Swedish lines varies
# by this much and more (Berggren, rolling stiffness measurements, 2009).
name: ballasted with a soft spot and a stiff stretch
under_each_wheel:
  mass_kg: 250.0
  stiffness_N_per_m: 9.0e7
  damping_Ns_per_m: 1.2e5
sections:
  - {from_m: 120.0, to_m: 170.0, stiffness_scale: 0.6}
  - {from_m: 260.0, to_m: 330.0, stiffness_scale: 1.5}
