"""``rgb_array`` rendering of the vehicle environments with matplotlib (Agg, no display).

One figure per environment, created on the first ``render()`` and reused (the
artists' data are updated, nothing is re-created), so a frame costs one Agg draw.
Left: top-down view of the path(s) with each car drawn as an oriented rectangle
(length ``lf + lr + 1 m`` overhang, width 1.8 m) and an arrow for its heading.
Right: time traces of selected states of the first vehicle.
"""

from __future__ import annotations

import numpy as np

# matplotlib is imported by the renderer's methods: only an environment that renders loads it (``import vehicle_env``
# and the environments' module stay light)

CAR_WIDTH = 1.8  # m
OVERHANG = 0.5  # m, front and rear beyond the axles


class VehicleRenderer:
    """Draws frames for a :class:`~vehicle_env.envs.base.VehicleSim`.

    ``traces``: ``((label, state index), ...)`` plotted against time on the right.
    """

    width_px = 800
    height_px = 400
    dpi = 80

    def __init__(self, sim, title: str = "vehicle", traces: tuple[tuple[str, int], ...] = ()) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.sim = sim
        self.title = title
        self.trace_names = tuple(name for name, _ in traces)
        self.trace_index = tuple(j for _, j in traces)
        self.fig = Figure(figsize=(self.width_px / self.dpi, self.height_px / self.dpi), dpi=self.dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        n = max(len(self.trace_names), 1)
        gs = self.fig.add_gridspec(n, 2, width_ratios=(1.3, 1.0), left=0.08, right=0.97, top=0.92, bottom=0.1,
                                   wspace=0.25, hspace=0.15)
        self.ax_map = self.fig.add_subplot(gs[:, 0])
        self.ax_map.set_xlabel("X [m]")
        self.ax_map.set_ylabel("Y [m]")
        self.ax_map.set_aspect("equal", adjustable="box")
        self.ax_map.grid(True, alpha=0.3)
        self.title_text = self.ax_map.set_title(self.title)
        self.ax_tr = []
        self.tr_lines = []
        for k, name in enumerate(self.trace_names):
            ax = self.fig.add_subplot(gs[k, 1])
            ax.set_ylabel(name, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, alpha=0.3)
            if k < len(self.trace_names) - 1:
                ax.tick_params(labelbottom=False)
            else:
                ax.set_xlabel("t [s]")
            (line,) = ax.plot([], [], lw=1.2, color="C0")
            self.ax_tr.append(ax)
            self.tr_lines.append(line)
        self.path_lines: list = []
        self.cars: list = []
        self.heads: list = []

    def _car_polygon(self, pose: np.ndarray, lf: float, lr: float) -> np.ndarray:
        X, Y, psi = pose
        front, rear = lf + OVERHANG, -(lr + OVERHANG)
        w = CAR_WIDTH / 2
        body = np.array([[front, w], [front, -w], [rear, -w], [rear, w]])
        c, s = np.cos(psi), np.sin(psi)
        rot = np.array([[c, -s], [s, c]])
        return body @ rot.T + np.array([X, Y])

    def draw(self, paths: list[np.ndarray], t: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Frame ``(H, W, 3) uint8``.

        ``paths``: per vehicle a ``(T_i, 3)`` array of poses ``[X, Y, psi]``;
        ``t (T,)`` and ``states (T, nx)``: history of the first vehicle for the traces.
        """
        from matplotlib.patches import Polygon

        while len(self.path_lines) < len(paths):
            k = len(self.path_lines)
            (line,) = self.ax_map.plot([], [], lw=1.0, color=f"C{k % 10}", alpha=0.8)
            car = Polygon(np.zeros((4, 2)), closed=True, fc=f"C{k % 10}", ec="k", lw=0.8, alpha=0.9)
            self.ax_map.add_patch(car)
            (head,) = self.ax_map.plot([], [], color="k", lw=1.0)
            self.path_lines.append(line)
            self.cars.append(car)
            self.heads.append(head)
        lf = self.sim.p["lf"]
        lr = self.sim.p["lr"]
        for k, line in enumerate(self.path_lines):
            visible = k < len(paths) and len(paths[k]) > 0
            for artist in (line, self.cars[k], self.heads[k]):
                artist.set_visible(visible)
            if not visible:
                continue
            p = paths[k]
            line.set_data(p[:, 0], p[:, 1])
            pose = p[-1]
            self.cars[k].set_xy(self._car_polygon(pose, float(lf[k]), float(lr[k])))
            tip = pose[:2] + (float(lf[k]) + 2.0) * np.array([np.cos(pose[2]), np.sin(pose[2])])
            self.heads[k].set_data([pose[0], tip[0]], [pose[1], tip[1]])
        allp = np.concatenate([p[:, :2] for p in paths if len(p)], axis=0) if any(len(p) for p in paths) else None
        if allp is not None:
            lo, hi = allp.min(axis=0), allp.max(axis=0)
            centre, half = (lo + hi) / 2.0, max(float(np.max(hi - lo)) / 2.0, 0.0) + 5.0
            self.ax_map.set_xlim(centre[0] - half, centre[0] + half)
            self.ax_map.set_ylim(centre[1] - half, centre[1] + half)
        if len(t):
            self.title_text.set_text(f"{self.title}  t = {t[-1]:.2f} s")
            for line, ax, j in zip(self.tr_lines, self.ax_tr, self.trace_index):
                y = states[:, j]
                line.set_data(t, y)
                ax.set_xlim(0.0, max(float(t[-1]), self.sim.dt))
                ymin, ymax = float(np.min(y)), float(np.max(y))
                pad = max(0.05 * (ymax - ymin), 1e-3 * max(abs(ymax), 1.0), 1e-3)
                ax.set_ylim(ymin - pad, ymax + pad)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self.fig.clear()
