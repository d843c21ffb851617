# Profile `closed-loop` (CPU, `make closed-loop`): the closed-loop check on a backbone pretrained
# on four times the default corpus, 24 libero_90 tasks with 6 scripted demos each (144 episodes
# against 36). Side by side with the default corpus it lifted the three closed-loop experts from
# 13 and 20 of 30 episodes (two runs) to 25 of 30 (docs/results/closed-loop.md, section 3).
# Deep-merged over default: the closed_loop section and everything else are the default's.
demos:
  tasks_by_suite:
    libero_90: [0, 2, 7, 9, 10, 14, 17, 19, 20, 24, 26, 30, 36, 38, 43, 44, 47, 51, 55, 60, 67, 70, 79, 84]
  episodes_by_suite: {libero_90: 6}
