# csv + wandb (offline unless WANDB_MODE says otherwise); PNGs always go to <run>/media.
backends: [csv, wandb]
project: trl_staterep
mode: null                   # null: $WANDB_MODE, else offline
group: null
