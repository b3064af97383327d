# csv + wandb (offline unless WANDB_MODE says otherwise); PNGs always go to <run>/media.
# trl_staterep.configs.LoggerConfig's defaults (mode: null = $WANDB_MODE, else offline).
