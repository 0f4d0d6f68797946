"""PPO fine-tuning of the zoo's MF + Disp Square policy (1 NFE) on low-dim Square, one chunk per
decision (``dm1.finetune``; ``docs/finetune.md``). The knobs are measured there before they are defaults."""

from dm1.finetune import FinetuneConfig, main

RECIPE = FinetuneConfig(name="ft_mf_disp_square", init="zoo/square_mf_disp.pt")

if __name__ == "__main__":
    main(RECIPE)
