"""evaluation: the FDIR evaluation campaign's pure layer (trials, scoring, statistics).

Built on `fdir` alone (and numpy): nothing here reads a clock, a file or the command line.
``accelgw bench fdir`` (gateway.bench.campaign) parses the arguments into a
`evaluation.campaign.Plan`, runs its units of work over a process pool, shows the progress and
writes the JSON and the report. Modules:

- `evaluation.trials`: what a trial is: the fault kinds and sizes, the seeds, the campaign's
  configuration, the exercise flight and the injected faults;
- `evaluation.scoring`: one trial's score against the ground truth;
- `evaluation.statistics`: the summary of a cell, binomial and Poisson bounds, the paired
  comparison of two methods and its sign test;
- `evaluation.runner`: `TrialRunner`, which flies the trials with every method (the peers'
  baselines among them) and the statistical-limit cell;
- `evaluation.campaign`: the plan, its units of work and the campaign's JSON document.
"""
