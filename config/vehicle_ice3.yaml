# Reference vehicle: ICE3-type power car (docs/vehicle.md).
#
# A vehicle is data. Coordinates are REP 103 in the vehicle frame: x forward
# from the car body centre, y to the left, z up from the rail top. Each body
# has five DOFs (y, z, phi, theta, psi); M, C, K, W^v and W^a are assembled
# from the lists below by train_track_monitor.vehicle, never typed in.
#
# Heights follow the symbols of vehicle.md:
#   wheelset centre      z = R0                          = 0.46 m
#   bogie CG             z = R0 + h_tw                   = 0.41 m  (h_tw = -0.05 m)
#   secondary suspension z = R0 + h_tw + h_ts            = 0.71 m  (h_ts = 0.30 m)
#   car body CG          z = R0 + h_tw + h_ts + h_cs     = 1.51 m  (h_cs = 0.80 m)
# Longitudinal: bogies at x = +-lc (lc = 8.6875 m), wheelsets at +-lt (lt = 1.25 m)
# from their bogie centre; ws_1 leads.
name: ICE3-type power car

bodies:
  - {name: car,     mass_kg: 48000, inertia_kg_m2: [1.15e5, 2.7e6, 2.7e6], cg_m: [0.0, 0.0, 1.51]}
  - {name: bogie_1, mass_kg: 3200,  inertia_kg_m2: [3200, 7200, 6800],     cg_m: [8.6875, 0.0, 0.41]}
  - {name: bogie_2, mass_kg: 3200,  inertia_kg_m2: [3200, 7200, 6800],     cg_m: [-8.6875, 0.0, 0.41]}
  - {name: ws_1,    mass_kg: 2400,  inertia_kg_m2: [1200, 100, 1200],      cg_m: [9.9375, 0.0, 0.46]}
  - {name: ws_2,    mass_kg: 2400,  inertia_kg_m2: [1200, 100, 1200],      cg_m: [7.4375, 0.0, 0.46]}
  - {name: ws_3,    mass_kg: 2400,  inertia_kg_m2: [1200, 100, 1200],      cg_m: [-7.4375, 0.0, 0.46]}
  - {name: ws_4,    mass_kg: 2400,  inertia_kg_m2: [1200, 100, 1200],      cg_m: [-9.9375, 0.0, 0.46]}

# Linear spring-dampers between two bodies, acting along `direction` at the
# point `at_m` (the same point on both bodies in the reference configuration).
# `mirror_y: true` adds the mirror image at -y: the two are named
# <group>_left (+y) and <group>_right (-y). `group` names a family of
# elements that a perturbation can scale together (e.g. primary_z).
connections:
  # secondary suspension (ksz, csz; ksy, csy; ksx) at y = +-b2 = 0.95 m
  - {group: secondary_z, between: [car, bogie_1], at_m: [8.6875, 0.95, 0.71], direction: z, k_N_per_m: 4.0e5, c_Ns_per_m: 6.0e4, mirror_y: true}
  - {group: secondary_y, between: [car, bogie_1], at_m: [8.6875, 0.95, 0.71], direction: y, k_N_per_m: 4.8e5, c_Ns_per_m: 3.0e4, mirror_y: true}
  - {group: secondary_x, between: [car, bogie_1], at_m: [8.6875, 0.95, 0.71], direction: x, k_N_per_m: 1.79e5, c_Ns_per_m: 0.0, mirror_y: true}
  - {group: secondary_z, between: [car, bogie_2], at_m: [-8.6875, 0.95, 0.71], direction: z, k_N_per_m: 4.0e5, c_Ns_per_m: 6.0e4, mirror_y: true}
  - {group: secondary_y, between: [car, bogie_2], at_m: [-8.6875, 0.95, 0.71], direction: y, k_N_per_m: 4.8e5, c_Ns_per_m: 3.0e4, mirror_y: true}
  - {group: secondary_x, between: [car, bogie_2], at_m: [-8.6875, 0.95, 0.71], direction: x, k_N_per_m: 1.79e5, c_Ns_per_m: 0.0, mirror_y: true}
  # primary suspension (kpz, cpz; kpy, cpy; kpx) at y = +-b1 = 1.0 m, wheelset centre height
  - {group: primary_z, between: [bogie_1, ws_1], at_m: [9.9375, 1.0, 0.46], direction: z, k_N_per_m: 1.04e6, c_Ns_per_m: 5.0e4, mirror_y: true}
  - {group: primary_y, between: [bogie_1, ws_1], at_m: [9.9375, 1.0, 0.46], direction: y, k_N_per_m: 3.0e6, c_Ns_per_m: 0.0, mirror_y: true}
  - {group: primary_x, between: [bogie_1, ws_1], at_m: [9.9375, 1.0, 0.46], direction: x, k_N_per_m: 1.168e7, c_Ns_per_m: 0.0, mirror_y: true}
  - {group: primary_z, between: [bogie_1, ws_2], at_m: [7.4375, 1.0, 0.46], direction: z, k_N_per_m: 1.04e6, c_Ns_per_m: 5.0e4, mirror_y: true}
  - {group: primary_y, between: [bogie_1, ws_2], at_m: [7.4375, 1.0, 0.46], direction: y, k_N_per_m: 3.0e6, c_Ns_per_m: 0.0, mirror_y: true}
  - {group: primary_x, between: [bogie_1, ws_2], at_m: [7.4375, 1.0, 0.46], direction: x, k_N_per_m: 1.168e7, c_Ns_per_m: 0.0, mirror_y: true}
  - {group: primary_z, between: [bogie_2, ws_3], at_m: [-7.4375, 1.0, 0.46], direction: z, k_N_per_m: 1.04e6, c_Ns_per_m: 5.0e4, mirror_y: true}
  - {group: primary_y, between: [bogie_2, ws_3], at_m: [-7.4375, 1.0, 0.46], direction: y, k_N_per_m: 3.0e6, c_Ns_per_m: 0.0, mirror_y: true}
  - {group: primary_x, between: [bogie_2, ws_3], at_m: [-7.4375, 1.0, 0.46], direction: x, k_N_per_m: 1.168e7, c_Ns_per_m: 0.0, mirror_y: true}
  - {group: primary_z, between: [bogie_2, ws_4], at_m: [-9.9375, 1.0, 0.46], direction: z, k_N_per_m: 1.04e6, c_Ns_per_m: 5.0e4, mirror_y: true}
  - {group: primary_y, between: [bogie_2, ws_4], at_m: [-9.9375, 1.0, 0.46], direction: y, k_N_per_m: 3.0e6, c_Ns_per_m: 0.0, mirror_y: true}
  - {group: primary_x, between: [bogie_2, ws_4], at_m: [-9.9375, 1.0, 0.46], direction: x, k_N_per_m: 1.168e7, c_Ns_per_m: 0.0, mirror_y: true}

# Wheel-rail contacts on a rigid track, at y = +-b0 = 0.75 m on the rail top
# (z = 0, i.e. R0 below the wheelset centre). Vertical: linearised Hertz
# spring kH against the rail, which is displaced by the roughness r; the input
# is p = kH r (Eq. 11.2). Lateral and longitudinal: springs kHy, kHx to the
# ground. Named w<N>_left / w<N>_right; the order is the channel order of
# interfaces.md.
contact:
  kH_N_per_m: 1.2e9
  kHy_N_per_m: 2.0e7
  kHx_N_per_m: 2.0e7
  wheels:
    - {name: w1, wheelset: ws_1, at_m: [9.9375, 0.75, 0.0], mirror_y: true}
    - {name: w2, wheelset: ws_2, at_m: [7.4375, 0.75, 0.0], mirror_y: true}
    - {name: w3, wheelset: ws_3, at_m: [-7.4375, 0.75, 0.0], mirror_y: true}
    - {name: w4, wheelset: ws_4, at_m: [-9.9375, 0.75, 0.0], mirror_y: true}

# Vertical accelerometers on the axle boxes: the wheelset point at y = +-b1,
# at the wheelset centre (above the wheel). Same names and order as the wheels.
sensors:
  - {name: w1, body: ws_1, at_m: [9.9375, 1.0, 0.46], direction: z, mirror_y: true}
  - {name: w2, body: ws_2, at_m: [7.4375, 1.0, 0.46], direction: z, mirror_y: true}
  - {name: w3, body: ws_3, at_m: [-7.4375, 1.0, 0.46], direction: z, mirror_y: true}
  - {name: w4, body: ws_4, at_m: [-9.9375, 1.0, 0.46], direction: z, mirror_y: true}
