# KukaGrasp-v0 as in write-up 001: no height hack (4-D action), max_steps 20, 48x48 RGB,
# 5 objects; reward 1 on a successful grasp, so the mean episode reward is the success rate.
name: KukaGrasp
image_size: 48
kwargs:
  max_steps: 20
  remove_height_hack: true
  num_objects: 5
test_kwargs:
  is_test: true              # the 100 held-out object meshes (random_urdfs/*0)
success_threshold: 0.5       # an episode succeeds when its summed reward exceeds this
