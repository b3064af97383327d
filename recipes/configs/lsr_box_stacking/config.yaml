# recipes/lsr_box_stacking.py: write-up 002's study. Encoders trained on the box-stacking pair
# datasets, a Latent Space Roadmap on their codes, its metrics and plans executed in the env.
#   python recipes/lsr_box_stacking.py                                  # the whole table, 3 seeds
#   python recipes/lsr_box_stacking.py preset=quick                     # <= 5 min end to end
#   python recipes/lsr_box_stacking.py 'models=[vae,vae_a,siamese]' 'datasets=[D_f]' 'seeds=[0]'
#   python recipes/lsr_box_stacking.py -m seeds=0,1,2                   # one job per seed, shared cells
#     (each job's report in runs/lsr_box_stacking/<run_name>/sweep/<date>/<job number>)
#   python recipes/lsr_box_stacking.py -m model.pixels.pool=4,8 'run_name=pool${model.pixels.pool}'
#     (a sweep over any setting but seeds: a run_name per point, else the points share cells/)
#   python recipes/lsr_box_stacking.py resume=true                      # after a kill
#   python recipes/lsr_box_stacking.py report_only=true logger=none     # table of the cells done so far
# One cell = (model, dataset, seed), kept in runs/lsr_box_stacking/<run_name>/cells/<cell>:
# train/ (the train_encoder run folder), roadmap.npz, roadmap.png, tsne.png and metrics.json.
# A cell with metrics.json is finished and reused by any later run of the same run_name.
defaults:
  - _self_
  - model@model.pixels: pixels
  - model@model.pca: pca
  - model@model.ae: ae
  - model@model.vae: vae
  - model@model.vae_a: vae_a
  - model@model.siamese: siamese
  - logger: default
  - preset: null

models: [pixels, pca, ae, vae, vae_a, siamese]   # names under `model`; a single name works too
datasets: [D_f, D_l, D_r, D_m]                     # a single name works too
seeds: [0, 1, 2]                                   # model seeds (init, batch order); an int works too
run_name: default
out_dir: runs/lsr_box_stacking/${run_name}
resume: false               # continue half-trained cells from their newest checkpoint
report_only: false          # only tabulate the finished cells (any settings; none run)
device: cpu
num_threads: 1              # torch intra-op threads (null: torch's default; 1 on a shared 2-core box)
progress: true

# Stage 1: the four pair datasets and their holdout sets, rendered from BoxStacking-v0 into
# `root` on first use and reused afterwards (a dataset is renamed into place only when complete).
data:
  size: 2500                # training pairs per dataset (write-up: 2500, 1598 action pairs)
  holdout_size: 2500        # holdout pairs (write-up: 2500); both images of each are observations
  image_size: 64            # write-up: 256; 64 is the CPU default
  seed: 0                   # dataset seed (the same data under every model seed)
  root: datasets
  train_path: ${data.root}/box_stacking_{variant}_${data.image_size}px_${data.size}_seed${data.seed}
  holdout_path: ${data.root}/box_stacking_{variant}_${data.image_size}px_${data.holdout_size}_seed${data.seed}_holdout

# Stage 2: training settings shared by the trained models (each model sets its own epochs).
train:
  batch_size: 64            # write-up 002: 64 (pairs for vae_a / siamese, images for vae / ae)
  optimizer:
    name: adam
    lr: 1.0e-3
  log_every: 10
  keep_checkpoints: 1
  visuals: false            # per-epoch reconstruction pictures in cells/<cell>/train/media

# Stage 3: the Latent Space Roadmap (write-up 002 appendix 5.2).
roadmap:
  min_cluster_size: 5       # HDBSCAN's only parameter in the write-up
  min_samples: null         # null: = min_cluster_size
  allow_single_cluster: false  # HDBSCAN's; on, codes of one state form a node, not noise

# Stage 4: metrics on the holdout set.
eval:
  n_pairs: 1000             # random holdout (start, goal) pairs for "% all" / "% any"
  seed: 0                   # seed of those pairs, the silhouette sample and the t-SNE
  execute: true             # also run every plan in BoxStacking
  silhouette_sample_size: 2000
  tsne_points: 2000         # write-up Fig. 2: 2000 encoded observations
  tsne_pca_dims: 50         # codes wider than this are PCA-reduced before t-SNE
  tsne_iter: 1000           # t-SNE iterations (scikit-learn's default; >= 250)
  threads: 1                # OpenMP / BLAS threads for HDBSCAN, PCA, t-SNE (null: no cap)

hydra:
  run:
    dir: ${out_dir}
  sweep:
    # Dated, as train_encoder's and ppo_vae's: undated, a second -m sweep wrote its jobs'
    # reports over the first's in sweep/<job.num>. The cells stay shared in ${out_dir}/cells.
    dir: ${out_dir}/sweep/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
