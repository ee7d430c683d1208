# The touch fixture task's objects: boxes held in the hand, each touching down on a pad.
categories:
  boxes:
    task: touch
    friction: 0.5
    density: 700.0
    instances:
      - {id: cube_30, side: 0.030, split: train}
      - {id: cube_40, side: 0.040, split: heldout}
