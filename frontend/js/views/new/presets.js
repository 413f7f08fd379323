// Presets fill the form; sweep presets also fill the grid (range text, parsed by the server).
export const PRESETS = {
  tiny: {
    label: "Tiny smoke test",
    title: "reach_2d, 300 steps: finishes in well under a minute",
    values: {
      task: "reach_2d",
      critic: "mc_dropout",
      steps: 300,
      eval_every: 2,
      eval_episodes: 2,
      n_candidates: 64,
      grid_size: 16,
      batch_size: 64,
      hidden: 64,
    },
  },
  fig3: {
    label: "Fig. 3 (2-D reach)",
    title: "reach_2d with MC Dropout, 10k steps, argmax goals",
    values: { task: "reach_2d", critic: "mc_dropout", steps: 10000, goal_selection: "argmax" },
  },
  fig5: {
    label: "Fig. 5 (2-D obstacle)",
    title: "reach_obstacle_2d with MC Dropout, 10k steps",
    values: { task: "reach_obstacle_2d", critic: "mc_dropout", steps: 10000 },
  },
  fig4: {
    label: "Fig. 4 sweep (dropout rates)",
    title: "Sweep: MC Dropout p in 0.05-0.5 on push, 5 seeds",
    values: { task: "push", critic: "mc_dropout" },
    grid: { seed: "0:5", dropout: "0.05, 0.1, 0.2, 0.5" },
  },
  critics: {
    label: "Critics sweep",
    title: "Sweep: nn vs MC Dropout vs Deep Ensemble on reach_2d, 3 seeds",
    values: { task: "reach_2d", steps: 10000 },
    grid: { seed: "0:3", critic: ["nn", "mc_dropout", "ensemble"], goal_selection: [] },
  },
};
