# The 6-DoF-pose baseline's templates (agent pose_icp, paper Sec. V-C, Table II): one instance per
# category, a training instance of sim_dart/objects.yaml, whose geometry the baseline plans for whatever
# instance it meets. Keys as in objects.yaml's peg-hole entries, metres. fit_peg: false for a peg
# pre-fixed in the hand with a known pose (USB): only the hole is fitted.
printed: {shape: square, side: 0.020, length: 0.080, depth: 0.030, clearance: 0.0002, chamfer: 0.0}
lego: {shape: square, side: 0.0158, length: 0.060, depth: 0.017, clearance: 0.00005, chamfer: 0.002}
usb: {shape: rect, x: 0.0120, y: 0.0045, length: 0.045, depth: 0.012, clearance: 0.0001, chamfer: 0.0005, fit_peg: false}
# kind: mug (task place): a mug of objects.yaml's mugs (radius, height, handle as there) and the coaster it
# is placed on (its size, lying on the table).
mugs: {kind: mug, radius: 0.028, height: 0.085, handle: {reach: 0.024, span: 0.050, thickness: 0.007, width: 0.014}, coaster: [0.10, 0.10, 0.006]}
