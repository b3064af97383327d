# Issue 15 step 1, session 11: a reconstruction weight that marks the OBJECTS. The frames
# (tools/studies/ppo_vae_encoders/collect_s11.py) carry `object_ids`, the uint8 48x48 map of
# which object each pixel shows (KukaGraspEnv(object_mask=True)); `recon_mask_key` makes
# VAELoss add recon_mask_weight * sum(mask * nll) over those pixels (nonzero id = 1), on its
# own or beside the edge-weighted term (which marks the arm). Objects cover ~7 % of a frame,
# so weight 10 gives them about half of the reconstruction loss, 30 about 70 %.
# Every candidate: conv VAE, latent 10, beta 0.1, seed 0, 8 epochs (a 1200 s budget guards a
# loaded machine); the rows are compared at equal epochs, with s11_edges5 the session-10
# recipe on the same frames.
defaults: {epochs: 8, batch_size: 64, lr: 1.0e-3, seed: 0}
candidates:
  s11_edges5_mask10:
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0,
           recon_mask_key: object_ids, recon_mask_weight: 10.0}
    stop: {budget_s: 1200}
  s11_mask30:
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_mask_key: object_ids, recon_mask_weight: 30.0}
    stop: {budget_s: 1200}
  s11_edges5:                  # the baseline: session 10's best recipe, same frames and epochs
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}
    stop: {budget_s: 1200}
  s11_edges5_mask10_dil2:      # the mask grown by 2 px: it also charges for the tray ring
    encoder: {family: conv, latent_dim: 10, width: 32}   # around each object (the outline)
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0,
           recon_mask_key: object_ids, recon_mask_weight: 10.0, recon_mask_dilate: 2}
    stop: {budget_s: 1200}
  s11_edges5_mask30:
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0,
           recon_mask_key: object_ids, recon_mask_weight: 30.0}
    stop: {budget_s: 1200}
  s11_mask10:
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_mask_key: object_ids, recon_mask_weight: 10.0}
    stop: {budget_s: 1200}
  s11_edges5_mask30_dec64:     # a larger decoder (width 64) behind the same encoder
    encoder: {family: conv, latent_dim: 10, width: 32, decoder_width: 64}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0,
           recon_mask_key: object_ids, recon_mask_weight: 30.0}
    stop: {budget_s: 1200}
