"""The tune stage: an Optuna study of the ST-BeamsNet hyper-parameters inside one fold's training missions."""
