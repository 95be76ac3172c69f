"""Generic binary genetic algorithm of section 4.3.4 (steps 1-7).

- coding: each parameter x_i in [lo, hi] is a k_i-bit unsigned integer M_i,
  x_i = lo + M_i (hi - lo) / (2^k_i - 1) (the chapter's formula with a = hi, b = lo), and the
  parameters are cascaded into one chromosome;
- selection: roulette, P_i = f_i / sum f (step 3);
- crossover: pairs matched at random, each pair crossed with probability Pc = 0.6 at 3
  random cut points (step 4);
- mutation: each individual with probability Pm = 0.1 gets one random bit inverted
  (single-point mutation, step 5);
- stagnation rule: if the best fitness has not changed for 15 generations, Pm is raised by
  10 %; if it still does not change for 5 more generations the GA stops (step 6);
- convergence: stop when delta f = f_max - f_min < 0.05 over the population (step 7).

Choices the chapter leaves open (documented in README "Design studies"): one elite individual
is carried over unchanged (without it "the best fitness does not change" is ill-defined
under roulette sampling), and a generation cap stops runs that meet neither rule.

Fitness evaluation goes through any ``concurrent.futures.Executor``-like object with
``submit(fn, *args) -> future`` (``ProcessPoolExecutor``, ``ThreadPoolExecutor``, or a
``dask.distributed.Client``), so ``evaluate`` must be a picklable top-level function.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "BinaryCoding",
    "GAConfig",
    "GAResult",
    "Gene",
    "StagnationRule",
    "crossover_population",
    "mutate",
    "roulette_select",
    "run_ga",
    "three_point_crossover",
]


@dataclass(frozen=True)
class Gene:
    """One optimised parameter: name, bounds [lo, hi] (SI units of the parameter), bits."""

    name: str
    lo: float
    hi: float
    bits: int = 12

    def __post_init__(self) -> None:
        if not (self.hi > self.lo):
            raise ValueError(f"gene {self.name}: hi must exceed lo")
        if not (1 <= self.bits <= 52):
            raise ValueError(f"gene {self.name}: bits must be 1..52")


@dataclass(frozen=True)
class BinaryCoding:
    """Cascaded binary chromosome of section 4.3.4 step 1."""

    genes: tuple[Gene, ...]

    @property
    def n_bits(self) -> int:
        return sum(g.bits for g in self.genes)

    def decode(self, chromosome: np.ndarray) -> np.ndarray:
        """Bool array (n_bits,) -> parameter values (len(genes),)."""
        chromosome = np.asarray(chromosome, bool)
        if chromosome.shape != (self.n_bits,):
            raise ValueError(f"chromosome must have {self.n_bits} bits")
        out, i = [], 0
        for g in self.genes:
            bits = chromosome[i:i + g.bits]
            M = int(sum(1 << (g.bits - 1 - j) for j, b in enumerate(bits) if b))
            out.append(g.lo + M * (g.hi - g.lo) / (2**g.bits - 1))
            i += g.bits
        return np.array(out)

    def encode(self, values: Sequence[float]) -> np.ndarray:
        """Nearest chromosome for parameter values (clipped to the bounds)."""
        bits: list[bool] = []
        for g, v in zip(self.genes, values, strict=True):
            M = int(round((min(max(v, g.lo), g.hi) - g.lo) / (g.hi - g.lo) * (2**g.bits - 1)))
            bits.extend(bool((M >> (g.bits - 1 - j)) & 1) for j in range(g.bits))
        return np.array(bits, bool)

    def random_population(self, size: int, rng: np.random.Generator) -> np.ndarray:
        """Step 2: size random chromosomes, shape (size, n_bits)."""
        return rng.random((size, self.n_bits)) < 0.5


def roulette_select(fitness: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of n individuals drawn with P_i = f_i / sum f (step 3). Fitness must be >= 0."""
    f = np.asarray(fitness, float)
    if np.any(~np.isfinite(f)) or np.any(f < 0):
        raise ValueError("roulette selection needs finite, non-negative fitness")
    total = f.sum()
    p = np.full(f.size, 1.0 / f.size) if total <= 0 else f / total
    return rng.choice(f.size, size=n, replace=True, p=p)


def three_point_crossover(a: np.ndarray, b: np.ndarray, rng: np.random.Generator,
                          points: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Swap alternate segments between `points` distinct random cuts (step 4).

    Bit by bit the children hold the parents' genes: c[i], d[i] is a[i], b[i] or b[i], a[i]."""
    n = a.size
    if n < 2:
        return a.copy(), b.copy()
    cuts = np.sort(rng.choice(np.arange(1, n), size=min(points, n - 1), replace=False))
    mask = np.zeros(n, bool)
    edges = [*cuts, n]
    for j in range(0, len(edges) - 1, 2):
        mask[edges[j]:edges[j + 1]] = True
    c, d = a.copy(), b.copy()
    c[mask], d[mask] = b[mask], a[mask]
    return c, d


def crossover_population(pop: np.ndarray, pc: float, rng: np.random.Generator,
                         points: int = 3) -> np.ndarray:
    """Match individuals at random in pairs; each pair crosses with probability pc."""
    out = pop.copy()
    order = rng.permutation(len(pop))
    for i in range(0, len(order) - 1, 2):
        if rng.random() < pc:
            ia, ib = order[i], order[i + 1]
            out[ia], out[ib] = three_point_crossover(pop[ia], pop[ib], rng, points)
    return out


def mutate(pop: np.ndarray, pm: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Single-point mutation (step 5): each individual, with probability pm, gets one random
    bit inverted. Returns (new population, bool mask of mutated individuals)."""
    out = pop.copy()
    hit = rng.random(len(pop)) < pm
    for i in np.flatnonzero(hit):
        j = rng.integers(pop.shape[1])
        out[i, j] = ~out[i, j]
    return out, hit


@dataclass
class StagnationRule:
    """Step 6: after `patience` generations without a change of the best fitness, raise Pm
    by `boost` (10 %); after `extra` more such generations, report convergence."""

    pm: float = 0.1
    patience: int = 15
    boost: float = 0.10
    extra: int = 5
    rtol: float = 1e-9
    best: float = -math.inf
    stagnant: int = 0
    boosted: bool = False

    def update(self, best: float) -> bool:
        """Feed this generation's best fitness; returns True when the GA should stop."""
        if best > self.best + self.rtol * max(1.0, abs(self.best)) or self.best == -math.inf:
            self.best = best
            self.stagnant = 0
            self.boosted = False
            return False
        self.stagnant += 1
        if self.stagnant == self.patience and not self.boosted:
            self.pm = min(1.0, self.pm * (1.0 + self.boost))
            self.boosted = True
        return self.boosted and self.stagnant >= self.patience + self.extra


@dataclass(frozen=True)
class GAConfig:
    """Section 4.3.4 settings by default."""

    population: int = 100
    pc: float = 0.6
    pm: float = 0.1
    crossover_points: int = 3
    patience: int = 15
    pm_boost: float = 0.10
    extra: int = 5
    delta_f: float = 0.05
    max_generations: int = 200
    elitism: int = 1
    chunks: int = 8          # evaluation jobs submitted per generation


@dataclass
class GAResult:
    best_x: np.ndarray
    best_fitness: float
    best_info: Any
    generations: int
    stop_reason: str
    history: list[dict[str, float]] = field(default_factory=list)
    evaluations: int = 0


def evaluate_chunk(evaluate: Callable[[tuple[float, ...], Any], tuple[float, Any]],
                   xs: list[tuple[float, ...]], context: Any) -> list[tuple[float, Any]]:
    """Top-level (picklable) worker: evaluate several individuals in one job."""
    return [evaluate(x, context) for x in xs]


class _SerialExecutor(Executor):
    def submit(self, fn, /, *args, **kwargs) -> Future:  # type: ignore[override]
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # pragma: no cover - surfaced via result()
            fut.set_exception(exc)
        return fut


def run_ga(
    evaluate: Callable[[tuple[float, ...], Any], tuple[float, Any]],
    coding: BinaryCoding,
    config: GAConfig = GAConfig(),
    *,
    context: Any = None,
    rng: np.random.Generator | int | None = None,
    executor: Any = None,
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> GAResult:
    """Run the GA maximising fitness. `evaluate(x, context) -> (fitness >= 0, info)` is a
    top-level function; `executor` has ``submit`` (None: evaluate in this process)."""
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    executor = executor or _SerialExecutor()
    cache: dict[tuple[float, ...], tuple[float, Any]] = {}

    def fitness_of(pop: np.ndarray) -> np.ndarray:
        xs = [tuple(float(v) for v in coding.decode(c)) for c in pop]
        todo = sorted({x for x in xs if x not in cache})
        if todo:
            n_chunks = max(1, min(config.chunks, len(todo)))
            parts = [todo[i::n_chunks] for i in range(n_chunks)]
            futures = [executor.submit(evaluate_chunk, evaluate, part, context) for part in parts]
            for part, fut in zip(parts, futures):
                for x, res in zip(part, fut.result()):
                    cache[x] = (float(res[0]), res[1])
        return np.array([cache[x][0] for x in xs])

    stag = StagnationRule(pm=config.pm, patience=config.patience, boost=config.pm_boost,
                          extra=config.extra)
    pop = coding.random_population(config.population, rng)
    f = fitness_of(pop)
    history: list[dict[str, float]] = []
    reason = "max_generations"
    gen = 0
    while True:
        ib = int(np.argmax(f))
        rec = {"generation": gen, "f_max": float(f.max()), "f_min": float(f.min()),
               "f_mean": float(f.mean()), "pm": stag.pm}
        history.append(rec)
        if progress:
            progress(gen, rec)
        if stag.update(float(f[ib])):
            reason = "stagnation"
            break
        if f.max() - f.min() < config.delta_f:
            reason = "delta_f"
            break
        if gen >= config.max_generations:
            break
        elite = pop[np.argsort(f)[::-1][: config.elitism]].copy()
        parents = pop[roulette_select(f, config.population, rng)]
        children = crossover_population(parents, config.pc, rng, config.crossover_points)
        children, _ = mutate(children, stag.pm, rng)
        if config.elitism:
            children[: config.elitism] = elite
        pop = children
        f = fitness_of(pop)
        gen += 1
    ib = int(np.argmax(f))
    x_best = tuple(float(v) for v in coding.decode(pop[ib]))
    return GAResult(best_x=np.array(x_best), best_fitness=float(f[ib]), best_info=cache[x_best][1],
                    generations=gen, stop_reason=reason, history=history, evaluations=len(cache))
