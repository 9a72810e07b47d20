# A stiffer, slab-like track (model/track.py): the rail on stiff pads over a
# concrete slab. Less moving mass (the rail alone, m_t = 150 kg), a support
# stiffness about three times the ballasted track's and less damping: slab
# track has no ballast to dissipate energy (Zhai, "Vehicle-Track Coupled
# Dynamics", Springer 2020, ch. 2, slab-track parameters; Knothe & Grassie
# 1993, Vehicle System Dynamics 22, for the resonance range).
# With m_u = 1200 kg per wheel: f_P2 = sqrt(3.0e8 / 1350) / 2 pi = 75 Hz, zeta = 0.08.
name: slab
under_each_wheel:
  mass_kg: 150.0
  stiffness_N_per_m: 3.0e8
  damping_Ns_per_m: 1.0e5
