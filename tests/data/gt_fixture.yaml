# Hand-built ground truth for tests/test_eval_scoring.py (the format of backend/eval/ground_truth.py).
# A dining table with a cup on it and a chair beside it, on a floor; a plant that is no COCO
# class; a book seen in too few frames to be in recall's scope.
format_version: 1
name: eval-fixture
objects:
  - {id: 1, category: dining table, synonyms: [table], coco: dining table, center: [0.0, 0.0, 0.375],
     extent: [1.2, 0.8, 0.75], yaw: 0.0, structural: false, frames_visible: 100, checked_in_frames: [0, 10]}
  - {id: 2, category: cup, synonyms: [], coco: cup, center: [0.2, 0.1, 0.8], extent: [0.08, 0.08, 0.1],
     yaw: 0.0, structural: false, frames_visible: 50}
  - {id: 3, category: floor, synonyms: [ground], coco: null, center: [0.0, 0.0, -0.05], extent: [6.0, 6.0, 0.1],
     yaw: 0.0, structural: true, frames_visible: 200}
  - {id: 4, category: chair, synonyms: [], coco: chair, center: [1.2, 0.0, 0.45], extent: [0.5, 0.5, 0.9],
     yaw: 0.0, structural: false, frames_visible: 80}
  - {id: 5, category: plant, synonyms: [], coco: null, center: [-2.0, 2.0, 0.3], extent: [0.4, 0.4, 0.6],
     yaw: 0.0, structural: false, frames_visible: 40}
  - {id: 6, category: book, synonyms: [], coco: book, center: [-0.3, -0.2, 0.77], extent: [0.2, 0.15, 0.04],
     yaw: 0.0, structural: false, frames_visible: 3}
relations:
  - {subject: 2, relation: on, object: 1}
  - {subject: 1, relation: on, object: 3}
  - {subject: 4, relation: near, object: 1}
  - {subject: 6, relation: on, object: 1}
