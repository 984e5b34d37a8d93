"""AlignDiff's learning side, one folder per stage of the pipeline; a folder
imports only from the folders above it in this list:

- `learning.common`: atomic writes, checkpoints, the training loop, plots,
  torch devices and generators, ``NAME=VALUE`` command-line settings;
- `learning.data`: the robots, their attributes, behaviour generation, datasets;
- `learning.labels`: feedback pairs, label files, aggregation, active pair choice;
- `learning.models`: the attribute strength model, relabelling, the diffusion
  model and its samplers, the inverse dynamics model; each model's network
  and config in one module, its training in ``train_<model>``;
- `learning.baselines`: GC, SM and TDL on the same relabelled data;
- `learning.planning`: the AlignDiff planner and a live, steerable run;
- `learning.language`: plain-language instructions to attribute targets;
- `learning.evaluation`: trials, experiments, plots, human evaluation.

Nothing here imports Django.
"""
