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
  counts as checked in a frame only where it also holds >= 200 depth points there. Colour and depth are only roughly
  registered, so on the colour image small boxes sit up to ~20-40 px right of their object; boxes follow the depth.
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
objects:
- id: 1
  category: floor
  synonyms: [ground, carpet]
  coco: null
  center: [-0.3, 2.06, -1.535]
  extent: [4.6, 2.72, 0.05]
  yaw: 0.0
  structural: true
  frames_visible: 181
  checked_in_frames: [20, 40, 50, 60, 120, 150, 160, 199]
- id: 2
  category: wall
  synonyms: []
  coco: null
  center: [-0.3, 3.43, -0.565]
  extent: [4.6, 0.06, 1.93]
  yaw: 0.0
  structural: true
  frames_visible: 172
  checked_in_frames: [20, 60, 120, 150, 160, 199]
- id: 3
  category: wall
  synonyms: []
  coco: null
  center: [-2.61, 2.165, -0.565]
  extent: [0.06, 2.53, 1.93]
  yaw: 0.0
  structural: true
  frames_visible: 62
  checked_in_frames: [40, 50, 60, 160, 199]
- id: 4
  category: dining table
  synonyms: [table, kitchen table, wooden table]
  coco: dining table
  center: [0.085, 1.585, -1.165]
  extent: [2.21, 0.93, 0.73]
  yaw: 0.0
  structural: false
  frames_visible: 187
  checked_in_frames: [0, 80, 110, 130]
- id: 5
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [-0.417, 1.961, -1.12]
  extent: [0.493, 0.45, 0.82]
  yaw: 0.309
  structural: false
  frames_visible: 159
  checked_in_frames: [0, 10, 80, 100, 110, 130, 175, 190]
- id: 6
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [0.428, 1.985, -1.12]
  extent: [0.439, 0.45, 0.82]
  yaw: -0.423
  structural: false
  frames_visible: 105
  checked_in_frames: [80, 100, 110, 130, 140, 175]
- id: 7
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [-1.04, 1.658, -1.12]
  extent: [0.461, 0.45, 0.82]
  yaw: 1.049
  structural: false
  frames_visible: 147
  checked_in_frames: [0, 10, 80, 100, 175, 190]
- id: 8
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [1.094, 1.605, -1.12]
  extent: [0.42, 0.45, 0.82]
  yaw: -1.279
  structural: false
  frames_visible: 35
  checked_in_frames: [120, 130, 135, 140, 145]
- id: 9
  category: chair
  synonyms: [dining chair, wooden chair]
  coco: chair
  center: [-0.366, 1.14, -1.12]
  extent: [0.42, 0.45, 0.82]
  yaw: 0.207
  structural: false
  frames_visible: 84
  checked_in_frames: [0, 10, 100, 110, 175]
- id: 10
  category: mug
  synonyms: [cup, coffee mug, white mug]
  coco: cup
  center: [-0.727, 1.779, -0.76]
  extent: [0.1, 0.1, 0.1]
  yaw: 0.0
  structural: false
  frames_visible: 125
  checked_in_frames: [0, 62, 80, 87, 110]
- id: 11
  category: mug
  synonyms: [cup, coffee mug]
  coco: cup
  center: [0.263, 1.656, -0.76]
  extent: [0.09, 0.09, 0.1]
  yaw: 0.0
  structural: false
  frames_visible: 93
  checked_in_frames: [110, 120, 130, 135, 145]
- id: 12
  category: plastic container
  synonyms: [container, storage box, plastic box, box, tub]
  coco: null
  center: [0.53, 1.62, -0.755]
  extent: [0.3, 0.24, 0.11]
  yaw: 0.0
  structural: false
  frames_visible: 67
  checked_in_frames: [110, 120, 130, 135, 145]
- id: 13
  category: game controller
  synonyms: [controller, gamepad, joypad, xbox controller]
  coco: null
  center: [0.761, 1.432, -0.785]
  extent: [0.16, 0.12, 0.05]
  yaw: 0.35
  structural: false
  frames_visible: 35
  checked_in_frames: [120, 130, 135, 145]
- id: 14
  category: magazine
  synonyms: [magazines, booklet, book]
  coco: book
  center: [-0.237, 1.492, -0.805]
  extent: [0.36, 0.26, 0.03]
  yaw: 0.174
  structural: false
  frames_visible: 117
  checked_in_frames: [0, 80, 110]
- id: 15
  category: magazine
  synonyms: [magazines, papers, booklet, leaflets, book]
  coco: book
  center: [-0.532, 1.701, -0.8]
  extent: [0.42, 0.4, 0.04]
  yaw: 0.409
  structural: false
  frames_visible: 140
  checked_in_frames: [0, 80, 110]
- id: 16
  category: sink
  synonyms: [kitchen sink, basin]
  coco: sink
  center: [-1.42, 3.044, -0.69]
  extent: [0.7, 0.5, 0.18]
  yaw: 0.0
  structural: false
  frames_visible: 172
  checked_in_frames: [65, 70, 80, 100, 120]
- id: 17
  category: keyboard
  synonyms: [computer keyboard]
  coco: keyboard
  center: [-0.4, 3.09, -0.63]
  extent: [0.45, 0.17, 0.04]
  yaw: 0.0
  structural: false
  frames_visible: 142
  checked_in_frames: [65, 70, 80, 100, 120, 145, 150]
- id: 18
  category: tv
  synonyms: [television, screen, monitor, display]
  coco: tv
  center: [1.256, 3.326, -0.174]
  extent: [0.61, 0.1, 0.51]
  yaw: 0.0
  structural: false
  frames_visible: 38
  checked_in_frames: [120, 135, 145, 150]
- id: 19
  category: tv
  synonyms: [television, screen, monitor, display]
  coco: tv
  center: [0.503, 3.332, -0.164]
  extent: [0.51, 0.1, 0.43]
  yaw: 0.0
  structural: false
  frames_visible: 92
  checked_in_frames: [70, 80, 100, 120, 150, 160]
- id: 20
  category: computer
  synonyms: [computer tower, pc, desktop computer]
  coco: null
  center: [0.01, 3.103, -1.29]
  extent: [0.25, 0.45, 0.44]
  yaw: 0.0
  structural: false
  frames_visible: 138
  checked_in_frames: [70, 80, 100, 150]
- id: 21
  category: book
  synonyms: [books]
  coco: book
  center: [-0.79, 3.025, -0.505]
  extent: [0.18, 0.15, 0.23]
  yaw: 0.0
  structural: false
  frames_visible: 143
  checked_in_frames: [65, 70, 80, 100, 120, 150, 160, 199]
- id: 22
  category: book
  synonyms: [books, open book]
  coco: book
  center: [-0.457, 3.236, -0.503]
  extent: [0.37, 0.12, 0.23]
  yaw: 0.0
  structural: false
  frames_visible: 141
  checked_in_frames: [70, 80, 100, 120, 150, 160, 199]
- id: 23
  category: shelf
  synonyms: [wall shelf, shelves]
  coco: null
  center: [0.95, 3.3, -0.71]
  extent: [1.9, 0.2, 0.04]
  yaw: 0.0
  structural: false
  frames_visible: 121
  checked_in_frames: [70, 80, 100, 120, 150, 160]
- id: 24
  category: counter
  synonyms: [countertop, kitchen counter, worktop]
  coco: null
  center: [-1.375, 3.085, -0.64]
  extent: [2.45, 0.67, 0.06]
  yaw: 0.0
  structural: false
  frames_visible: 188
  checked_in_frames: [20, 40, 60, 150]
- id: 25
  category: counter
  synonyms: [countertop, kitchen counter, worktop]
  coco: null
  center: [-2.3, 1.85, -0.64]
  extent: [0.6, 1.8, 0.06]
  yaw: 0.0
  structural: false
  frames_visible: 103
  checked_in_frames: [10, 20, 30, 40, 60]
- id: 26
  category: kitchen cabinet
  synonyms: [cabinet, cupboard, kitchen cupboard]
  coco: null
  center: [-1.39, 3.1, -1.1]
  extent: [2.42, 0.6, 0.86]
  yaw: 0.0
  structural: false
  frames_visible: 200
  checked_in_frames: [20, 40, 60, 150]
- id: 27
  category: kitchen cabinet
  synonyms: [cabinet, cupboard, kitchen cupboard]
  coco: null
  center: [-2.305, 1.95, -1.1]
  extent: [0.55, 1.7, 0.86]
  yaw: 0.0
  structural: false
  frames_visible: 122
  checked_in_frames: [10, 20, 30, 40, 60]
- id: 28
  category: kitchen cabinet
  synonyms: [cabinet, cupboard, wall cabinet]
  coco: null
  center: [-1.4, 3.24, 0.07]
  extent: [2.0, 0.28, 0.26]
  yaw: 0.0
  structural: false
  frames_visible: 57
  checked_in_frames: [60, 62, 65, 87]
- id: 29
  category: picture frame
  synonyms: [photo frame, frame, display stand]
  coco: null
  center: [-2.17, 2.73, -0.505]
  extent: [0.3, 0.3, 0.21]
  yaw: 0.0
  structural: false
  frames_visible: 97
  checked_in_frames: [10, 40, 50, 160, 199]
- id: 30
  category: picture frame
  synonyms: [photo frame, frame, display stand]
  coco: null
  center: [-2.25, 2.36, -0.53]
  extent: [0.24, 0.32, 0.16]
  yaw: 0.0
  structural: false
  frames_visible: 55
  checked_in_frames: [10, 40, 50, 199]
- id: 31
  category: picture frame
  synonyms: [photo frame, frame, display stand]
  coco: null
  center: [-2.16, 1.785, -0.48]
  extent: [0.32, 0.67, 0.26]
  yaw: 0.0
  structural: false
  frames_visible: 61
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
