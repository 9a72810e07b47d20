# Nominal ballasted track under each wheel: one track mass on a spring-damper
# to the ground (train_track_monitor/model/track.py). The wheel's linearised
# Hertz spring kH (vehicle file) joins the wheel to this mass; the rail
# roughness enters at the contact.
#
# Where the numbers come from (a nominal pick inside the published ranges, not
# one table copied):
# - Jenkins, Stephenson, Clayton, Morland & Lyon (1974), "The effect of track
#   and vehicle parameters on wheel/rail vertical dynamic forces", Railway
#   Engineering Journal 3: the P2 model, an unsprung mass on an equivalent
#   track mass, stiffness and damping; its resonance is the P2 force.
# - Knothe & Grassie (1993), "Modelling of railway track and vehicle/track
#   interaction at high frequencies", Vehicle System Dynamics 22: the wheelset
#   bouncing on the track ("P2 resonance") lies at roughly 40-100 Hz on
#   ballasted track, and is heavily damped by the ballast.
# - Zhai, "Vehicle-Track Coupled Dynamics" (Springer 2020), Ch. 2: rail, pad,
#   sleeper, ballast and subgrade parameters of ballasted track; lumped in
#   series they give a support stiffness of the order 50-150 MN/m per wheel
#   (track receptance measurements, e.g. Oscarsson 2001, Chalmers, agree).
# With the reference car's unsprung mass per wheel (half a 2400 kg wheelset,
# m_u = 1200 kg):
#   f_P2 = sqrt(k_t / (m_u + m_t)) / 2 pi = sqrt(9.0e7 / 1450) / 2 pi = 39.7 Hz
#   zeta = c_t / (2 sqrt(k_t (m_u + m_t)))                             = 0.17
# m_t = 250 kg: the rail over about two sleeper bays and the share of the
# sleepers that moves with the wheel.
name: ballasted
under_each_wheel:
  mass_kg: 250.0
  stiffness_N_per_m: 9.0e7
  damping_Ns_per_m: 1.2e5
