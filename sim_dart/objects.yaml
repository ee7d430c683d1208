# Object categories (paper Sec. V-A). Units: metres, kg/m^3. A category's task (default peg_hole) says
# which simulated task reads it. Peg-hole categories first, then the wiping erasers.
# A category holds what its instances share; each instance sets its own cross-section and lengths.
# shape: square (side), round (diameter), rect (x, y).
# clearance is the total play (hole size minus peg size); chamfer is the 45-degree lead-in at the rim.
# perceive_peg: false means the peg is pre-fixed in the hand with a known pose (USB), so only the hole
# is perceived. split marks instances used for training (train) or kept out of it (heldout).
categories:
  printed:
    friction: 0.4
    density: 1240.0         # PLA
    clearance: 0.0002
    chamfer: 0.0
    perceive_peg: true
    instances:
      - {id: square_15, shape: square, side: 0.015, length: 0.070, depth: 0.025, split: train}
      - {id: square_20, shape: square, side: 0.020, length: 0.080, depth: 0.030, split: train}
      - {id: square_28, shape: square, side: 0.028, length: 0.100, depth: 0.035, split: heldout}
      - {id: round_12, shape: round, diameter: 0.012, length: 0.070, depth: 0.025, split: train}
      - {id: round_20, shape: round, diameter: 0.020, length: 0.090, depth: 0.030, split: train}
      - {id: round_30, shape: round, diameter: 0.030, length: 0.110, depth: 0.035, split: heldout}
  lego:
    friction: 0.35
    density: 1050.0         # ABS
    clearance: 0.00005
    chamfer: 0.002
    perceive_peg: true
    instances:
      - {id: brick_1x1, shape: square, side: 0.0078, length: 0.050, depth: 0.012, chamfer: 0.0015, split: train}
      - {id: brick_2x2, shape: square, side: 0.0158, length: 0.060, depth: 0.017, split: train}
      - {id: brick_2x4, shape: rect, x: 0.0318, y: 0.0158, length: 0.070, depth: 0.017, split: train}
      - {id: brick_3x3, shape: square, side: 0.0238, length: 0.070, depth: 0.020, chamfer: 0.0025, split: heldout}
      - {id: brick_4x4, shape: square, side: 0.0318, length: 0.080, depth: 0.020, chamfer: 0.003, split: heldout}
  usb:
    friction: 0.3
    density: 2000.0
    clearance: 0.0001
    chamfer: 0.0005
    perceive_peg: false
    instances:
      - {id: usb_a, shape: rect, x: 0.0120, y: 0.0045, length: 0.045, depth: 0.012, split: train}
      - {id: usb_c, shape: rect, x: 0.0083, y: 0.0025, length: 0.040, depth: 0.007, chamfer: 0.0003, split: train}
      - {id: micro_usb, shape: rect, x: 0.0069, y: 0.0018, length: 0.040, depth: 0.006, chamfer: 0.0003, split: train}
      - {id: usb_a_long, shape: rect, x: 0.0120, y: 0.0045, length: 0.070, depth: 0.015, split: heldout}
      - {id: hdmi, shape: rect, x: 0.0140, y: 0.0045, length: 0.055, depth: 0.010, split: heldout}
  # Whiteboard erasers for the wiping task (paper Sec. V-A). kind: block (one felt block, length x width
  # x height) or handled (a felt base of that size with a handle on top, the part the hand holds; the
  # handle may sit off the felt's centre by dx, dy). friction is felt on board.
  erasers:
    task: wiping
    friction: 0.35
    density: 450.0          # foam, felt and a plastic back
    instances:
      - {id: block_s, kind: block, length: 0.100, width: 0.040, height: 0.025, split: train}
      - {id: block_m, kind: block, length: 0.120, width: 0.050, height: 0.030, split: train}
      - {id: handled_a, kind: handled, length: 0.120, width: 0.050, height: 0.015, handle: {length: 0.080, width: 0.025, height: 0.030}, split: train}
      - {id: handled_low, kind: handled, length: 0.130, width: 0.055, height: 0.030, handle: {length: 0.070, width: 0.025, height: 0.025}, split: train}
      - {id: block_l, kind: block, length: 0.150, width: 0.060, height: 0.035, split: heldout}
      - {id: handled_off, kind: handled, length: 0.120, width: 0.050, height: 0.020, handle: {length: 0.060, width: 0.025, height: 0.030, dx: 0.020, dy: 0.008}, split: heldout}
      - {id: block_narrow, kind: block, length: 0.090, width: 0.035, height: 0.040, friction: 0.4, split: heldout}
  # Mugs for the place task (kPAM's): a solid cylinder (radius, height: narrow enough for the Panda's
  # 80 mm finger span with a 5 mm detection error) and a C-shaped handle on its +x side (reach past the
  # body, span of the height, bar thickness, width). density gives the solid the mass of a hollow mug.
  mugs:
    task: place
    friction: 0.5
    density: 800.0
    instances:
      - {id: cup_s, radius: 0.026, height: 0.070, handle: {reach: 0.020, span: 0.040, thickness: 0.006, width: 0.012}, split: train}
      - {id: cup_m, radius: 0.028, height: 0.085, handle: {reach: 0.024, span: 0.050, thickness: 0.007, width: 0.014}, split: train}
      - {id: mug_tall, radius: 0.027, height: 0.105, handle: {reach: 0.022, span: 0.065, thickness: 0.007, width: 0.014}, split: train}
      - {id: mug_wide, radius: 0.030, height: 0.080, handle: {reach: 0.028, span: 0.055, thickness: 0.008, width: 0.016}, split: train}
      - {id: espresso, radius: 0.026, height: 0.060, handle: {reach: 0.018, span: 0.035, thickness: 0.006, width: 0.012}, split: heldout}
      - {id: mug_l, radius: 0.030, height: 0.100, handle: {reach: 0.030, span: 0.070, thickness: 0.008, width: 0.016}, split: heldout}
      - {id: latte, radius: 0.029, height: 0.115, handle: {reach: 0.025, span: 0.060, thickness: 0.007, width: 0.014}, split: heldout}
