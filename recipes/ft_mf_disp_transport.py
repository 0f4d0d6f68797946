"""PPO fine-tuning of the zoo's best Transport policy (MF + Disp, 1 NFE) on low-dim Transport, one
chunk per decision (``dm1.finetune``; ``docs/finetune.md``)."""

from dm1.finetune import FinetuneConfig, main

RECIPE = FinetuneConfig(name="ft_mf_disp_transport", init="zoo/transport_mf_disp_wide.pt")

if __name__ == "__main__":
    main(RECIPE)
