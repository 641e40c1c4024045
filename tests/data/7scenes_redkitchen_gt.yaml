format_version: 1
name: 7scenes-redkitchen
source: ../shared/data/7scenes-redkitchen (200 frames, every 3rd of 0..597), converted with `rag3dsg convert 7scenes` (--up auto)
frame: 'the converted capture''s map frame: z up, metres (T_map_dataset in conversion.json)'
method: |
  Frame numbers (checked_in_frames) are capture frame indices 0..199, i.e. dataset frame-NNNNNN with NNNNNN = 3 x index.
  Boxes were made from depth: the depth of every 2nd frame (every 4th pixel) was fused into a map-frame cloud, and
  top-down slices of it at floor, seat, table-top, counter-top and wall heights gave the extents of the table, chairs
  (from their back rails; the box runs from the rail 0.45 m towards the table, floor to the rail top), counters,
  cabinets, walls and floor; small objects (mugs, container, controller, magazines, books, keyboard, TVs, computer)
  were fitted to the depth points of hand-picked pixel regions in 1-2 frames (backend.eval.gt_overlay.fit_box) and
  then adjusted. Every box was drawn into the listed frames (python -m backend.eval.gt_overlay) and looked at; a box
  counts as checked in a frame only where it also holds >= 200 depth points there. The boxes were drawn on a capture
  whose depth was not registered to colour (small boxes then sat up to ~20-40 px right of their object in colour);
  boxes follow the depth. Since then `rag3dsg convert 7scenes` reprojects the depth into the colour camera, which
  leaves the 3D points where they were but levels the map frame from slightly different samples: every box was
  moved by that rotation (0.47 deg, T_map_new @ T_map_old^-1 applied to centres, its yaw change of -0.06 deg to yaws)
  and frames_visible recounted on the registered capture.
  The dining table is two equal wooden tables pushed together end to end with one continuous top; it is one object
  (the seam is visible in frames 100-130, but a map sees one surface and a person says "the table"). Its depth edges
  are not quite rectangular (near edge y 1.12-1.22), so its axis-aligned box is a compromise within ~5 cm. The L-shaped
  kitchen run is split into its two straight legs (back, left), each as a counter (black top, 6 cm slab) over a
  kitchen cabinet (red base units, floor to counter); the red wall cabinets above the back run are seen only from
  below (frames ~55-90), so their box holds the seen bottom 26 cm, not their full height. Books and magazines on the
  table are two stacks: the "Computer" magazine with the purple "Daedalus" booklet on it, and the stack of the
  magazine with a CD, a spiral-bound booklet and a teal folder. The three picture frames are the wooden display
  frames on trays on the left counter. Left out: a sixth chair on the near side of the table (x ~0.5), seen in
  colour in frames ~120-140 only closer than the Kinect's minimum depth, so it has no depth; the red tall unit at the
  far right (x ~2.0, frames ~135-150, seen edge-on), the white tall panel at the end of the left counter run
  (frames ~20-50, door or fridge: not sure which), and small wall items (leaflets pinned on the tiled wall and
  standing on the shelf, the wall phone, a mouse on the shelf), which are too small or too ambiguous to box.
  Relations hold only what is plain in the images; the picture frame at the counter's corner straddles both legs
  and has none. frames_visible: the object's box projects into the frame and >= 200 depth pixels fall in it
  grown by 3 cm (--count-visible, all 200 frames); floor-standing boxes also catch floor points at their base.
  The two TVs were moved 8-9 cm forward (centre y 3.326 and 3.333 -> 3.245) on 2026-12-24: the depth inside their
  x-z footprints, fused over every 2nd frame, has two layers, the screens' fronts at y 3.205-3.28 (1st-99th
  percentile) and the wall at 3.38-3.46, and the boxes had sat in the empty gap between them (fitted on the
  unregistered depth, whose pixels there were mostly wall). frames_visible and checked_in_frames were recounted for
  them (frames 70 and 120 dropped: 24 and 4 depth points in the new boxes).
objects:
- id: 1
  category: floor
  synonyms: [ground, carpet]
  coco: null
  center: [-0.299, 2.073, -1.518]
  extent: [4.6, 2.72, 0.05]
  yaw: -0.001
  structural: true
  frames_visible: 180
  checked_in_frames: [20, 40, 50, 60, 120, 150, 160, 199]
- id: 2
  category: wall
  synonyms: []
  coco: null
  center: [-0.297, 3.435, -0.537]
  extent: [4.6, 0.06, 1.93]
  yaw: -0.001
  structural: true
  frames_visible: 171
  checked_in_frames: [20, 60, 120, 150, 160, 199]
- id: 3
  category: wall
  synonyms: []
  coco: null
  center: [-2.608, 2.172, -0.546]
  extent: [0.06, 2.53, 1.93]
  yaw: -0.001
  structural: true
  frames_visible: 62
  checked_in_frames: [40, 50, 60, 160, 199]
- id: 4
  category: dining table
  synonyms: [table, kitchen table, wooden table]
  coco: dining table
  center: [0.086, 1.594, -1.152]
  extent: [2.21, 0.93, 0.73]
  yaw: -0.001
  structural: false
  frames_visible: 187
  checked_in_frames: [0, 80, 110, 130]
- id: 5
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [-0.416, 1.97, -1.104]
  extent: [0.493, 0.45, 0.82]
  yaw: 0.308
  structural: false
  frames_visible: 159
  checked_in_frames: [0, 10, 80, 100, 110, 130, 175, 190]
- id: 6
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [0.429, 1.994, -1.104]
  extent: [0.439, 0.45, 0.82]
  yaw: -0.424
  structural: false
  frames_visible: 104
  checked_in_frames: [100, 110, 130, 140, 175]
- id: 7
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [-1.039, 1.668, -1.106]
  extent: [0.461, 0.45, 0.82]
  yaw: 1.048
  structural: false
  frames_visible: 146
  checked_in_frames: [0, 10, 80, 100, 175, 190]
- id: 8
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [1.095, 1.613, -1.108]
  extent: [0.42, 0.45, 0.82]
  yaw: -1.28
  structural: false
  frames_visible: 35
  checked_in_frames: [120, 130, 135, 140, 145]
- id: 9
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [-0.366, 1.149, -1.111]
  extent: [0.42, 0.45, 0.82]
  yaw: 0.206
  structural: false
  frames_visible: 85
  checked_in_frames: [0, 10, 100, 110, 175]
- id: 10
  category: mug
  synonyms: [cup, coffee mug, white mug]
  coco: cup
  center: [-0.726, 1.786, -0.745]
  extent: [0.1, 0.1, 0.1]
  yaw: -0.001
  structural: false
  frames_visible: 125
  checked_in_frames: [0, 62, 80, 87, 110]
- id: 11
  category: mug
  synonyms: [cup, coffee mug]
  coco: cup
  center: [0.264, 1.662, -0.747]
  extent: [0.09, 0.09, 0.1]
  yaw: -0.001
  structural: false
  frames_visible: 93
  checked_in_frames: [110, 120, 130, 135, 145]
- id: 12
  category: plastic container
  synonyms: [container, storage box, plastic box, box, tub]
  coco: null
  center: [0.531, 1.625, -0.742]
  extent: [0.3, 0.24, 0.11]
  yaw: -0.001
  structural: false
  frames_visible: 67
  checked_in_frames: [110, 120, 130, 135, 145]
- id: 13
  category: game controller
  synonyms: [controller, gamepad, joypad, xbox controller]
  coco: null
  center: [0.762, 1.437, -0.774]
  extent: [0.16, 0.12, 0.05]
  yaw: 0.349
  structural: false
  frames_visible: 35
  checked_in_frames: [120, 130, 135, 145]
- id: 14
  category: magazine
  synonyms: [magazines, booklet, book]
  coco: book
  center: [-0.236, 1.499, -0.793]
  extent: [0.36, 0.26, 0.03]
  yaw: 0.173
  structural: false
  frames_visible: 116
  checked_in_frames: [0, 80, 110]
- id: 15
  category: magazine
  synonyms: [magazines, papers, booklet, leaflets, book]
  coco: book
  center: [-0.531, 1.708, -0.786]
  extent: [0.42, 0.4, 0.04]
  yaw: 0.408
  structural: false
  frames_visible: 140
  checked_in_frames: [0, 80, 110]
- id: 16
  category: sink
  synonyms: [kitchen sink, basin]
  coco: sink
  center: [-1.417, 3.051, -0.665]
  extent: [0.7, 0.5, 0.18]
  yaw: -0.001
  structural: false
  frames_visible: 172
  checked_in_frames: [65, 70, 80, 100, 120]
- id: 17
  category: keyboard
  synonyms: [computer keyboard]
  coco: keyboard
  center: [-0.397, 3.095, -0.605]
  extent: [0.45, 0.17, 0.04]
  yaw: -0.001
  structural: false
  frames_visible: 142
  checked_in_frames: [65, 70, 80, 100, 120, 145, 150]
- id: 18
  category: tv
  synonyms: [television, screen, monitor, display]
  coco: tv
  center: [1.259, 3.245, -0.148]
  extent: [0.61, 0.1, 0.51]
  yaw: -0.001
  structural: false
  frames_visible: 15
  checked_in_frames: [135, 145, 150]
- id: 19
  category: tv
  synonyms: [television, screen, monitor, display]
  coco: tv
  center: [0.506, 3.245, -0.138]
  extent: [0.51, 0.1, 0.43]
  yaw: -0.001
  structural: false
  frames_visible: 81
  checked_in_frames: [80, 100, 120, 150, 160]
- id: 20
  category: computer
  synonyms: [computer tower, pc, desktop computer]
  coco: null
  center: [0.012, 3.113, -1.265]
  extent: [0.25, 0.45, 0.44]
  yaw: -0.001
  structural: false
  frames_visible: 138
  checked_in_frames: [70, 80, 100, 150]
- id: 21
  category: book
  synonyms: [books]
  coco: book
  center: [-0.787, 3.03, -0.48]
  extent: [0.18, 0.15, 0.23]
  yaw: -0.001
  structural: false
  frames_visible: 143
  checked_in_frames: [65, 70, 80, 100, 120, 150, 160, 199]
- id: 22
  category: book
  synonyms: [books, open book]
  coco: book
  center: [-0.454, 3.24, -0.477]
  extent: [0.37, 0.12, 0.23]
  yaw: -0.001
  structural: false
  frames_visible: 141
  checked_in_frames: [70, 80, 100, 120, 150, 160, 199]
- id: 23
  category: shelf
  synonyms: [wall shelf, shelves]
  coco: null
  center: [0.953, 3.305, -0.684]
  extent: [1.9, 0.2, 0.04]
  yaw: -0.001
  structural: false
  frames_visible: 120
  checked_in_frames: [70, 80, 100, 120, 150, 160]
- id: 24
  category: counter
  synonyms: [countertop, kitchen counter, worktop]
  coco: null
  center: [-1.372, 3.091, -0.614]
  extent: [2.45, 0.67, 0.06]
  yaw: -0.001
  structural: false
  frames_visible: 187
  checked_in_frames: [20, 40, 60, 150]
- id: 25
  category: counter
  synonyms: [countertop, kitchen counter, worktop]
  coco: null
  center: [-2.299, 1.857, -0.623]
  extent: [0.6, 1.8, 0.06]
  yaw: -0.001
  structural: false
  frames_visible: 103
  checked_in_frames: [10, 20, 30, 40, 60]
- id: 26
  category: kitchen cabinet
  synonyms: [cabinet, cupboard, kitchen cupboard]
  coco: null
  center: [-1.388, 3.11, -1.074]
  extent: [2.42, 0.6, 0.86]
  yaw: -0.001
  structural: false
  frames_visible: 200
  checked_in_frames: [20, 40, 60, 150]
- id: 27
  category: kitchen cabinet
  synonyms: [cabinet, cupboard, kitchen cupboard]
  coco: null
  center: [-2.304, 1.961, -1.083]
  extent: [0.55, 1.7, 0.86]
  yaw: -0.001
  structural: false
  frames_visible: 122
  checked_in_frames: [10, 20, 30, 40, 60]
- id: 28
  category: kitchen cabinet
  synonyms: [cabinet, cupboard, wall cabinet]
  coco: null
  center: [-1.397, 3.241, 0.097]
  extent: [2.0, 0.28, 0.26]
  yaw: -0.001
  structural: false
  frames_visible: 57
  checked_in_frames: [60, 62, 65, 87]
- id: 29
  category: picture frame
  synonyms: [photo frame, frame, display stand]
  coco: null
  center: [-2.168, 2.736, -0.482]
  extent: [0.3, 0.3, 0.21]
  yaw: -0.001
  structural: false
  frames_visible: 97
  checked_in_frames: [10, 40, 50, 160, 199]
- id: 30
  category: picture frame
  synonyms: [photo frame, frame, display stand]
  coco: null
  center: [-2.248, 2.366, -0.509]
  extent: [0.24, 0.32, 0.16]
  yaw: -0.001
  structural: false
  frames_visible: 55
  checked_in_frames: [10, 40, 50, 199]
- id: 31
  category: picture frame
  synonyms: [photo frame, frame, display stand]
  coco: null
  center: [-2.159, 1.791, -0.464]
  extent: [0.32, 0.67, 0.26]
  yaw: -0.001
  structural: false
  frames_visible: 60
  checked_in_frames: [10, 30, 40, 50]
relations:
- {subject: 10, relation: 'on', object: 4}
- {subject: 11, relation: 'on', object: 4}
- {subject: 12, relation: 'on', object: 4}
- {subject: 13, relation: 'on', object: 4}
- {subject: 14, relation: 'on', object: 4}
- {subject: 15, relation: 'on', object: 4}
- {subject: 16, relation: part of, object: 24}
- {subject: 17, relation: 'on', object: 24}
- {subject: 21, relation: 'on', object: 24}
- {subject: 22, relation: 'on', object: 24}
- {subject: 30, relation: 'on', object: 25}
- {subject: 31, relation: 'on', object: 25}
