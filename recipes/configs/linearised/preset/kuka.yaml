# @package _global_
# Part 2, item 6 alone: KukaGrasp scripted grasps from the left/right shoulder and gripper
# cameras, the linearised VAE and a plain VAE shared by the views, progress and plan strips
# per view on held-out episodes. Sizes: the `kuka` block of config.yaml.
run_name: kuka-seed${seed}
stages: [kuka, report]
