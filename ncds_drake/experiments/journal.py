"""An experiment's journal: ``results.json`` holds every finished task's result, rewritten
atomically as each one finishes, so an interrupted sweep keeps what it finished and the
same command, run again, runs only the tasks still missing.

A result carries its task's fields (``dataclasses.asdict(task)``), which say whether an
entry belongs to a task of this run. The file stays what it always was, a JSON list of the
results; once the sweep is complete it holds exactly this run's tasks, in task order.
"""

import json
from dataclasses import asdict, fields
from pathlib import Path

from ncds_drake.errors import NCDSError
from ncds_drake.experiments.task import Task
from ncds_drake.files import atomic_write

TASK_FIELDS = [f.name for f in fields(Task)]


def as_json(value):
    """``value`` as it reads back from a JSON file (tuples become lists)."""
    return json.loads(json.dumps(value))


def task_key(fields_of_task: dict) -> str:
    """The identity of a task: its fields, as JSON."""
    return json.dumps(as_json({name: fields_of_task[name] for name in TASK_FIELDS}), sort_keys=True)


class Journal:
    """The results of ``tasks`` found in, and added to, the journal at ``path``."""

    def __init__(self, path, tasks: list[Task]):
        self.path = Path(path)
        self.keys = [task_key(asdict(t)) for t in tasks]
        self.entries = read_entries(self.path)

    def pending(self) -> list[int]:
        """The indices of the tasks with no result yet."""
        return [i for i, key in enumerate(self.keys) if key not in self.entries]

    def add(self, index: int, result: dict) -> None:
        """Record task ``index``'s result and rewrite the file."""
        self.entries[self.keys[index]] = as_json(result)
        self.write()

    def results(self) -> list[dict]:
        """Every task's result, in task order, as read back from the file."""
        return [self.entries[key] for key in self.keys]

    def write(self, complete: bool = False) -> Path:
        """This run's results in task order; until ``complete``, the other entries found in
        the file (another run's tasks) are kept after them."""
        ours = [self.entries[key] for key in self.keys if key in self.entries]
        others = [] if complete else [r for key, r in self.entries.items() if key not in set(self.keys)]
        return atomic_write(self.path, lambda f: json.dump(ours + others, f, indent=2))


def read_entries(path: Path) -> dict:
    """task key → result of the journal at ``path`` (none when there is no file)."""
    if not path.exists():
        return {}
    try:
        entries = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise NCDSError(f"{path}: not a readable journal of finished tasks ({type(exc).__name__}); move it away "
                        "to start the experiment over") from None
    if not isinstance(entries, list) or not all(isinstance(r, dict) and set(TASK_FIELDS) <= set(r) for r in entries):
        raise NCDSError(f"{path}: not a journal of finished tasks (expected a JSON list of results, each with the "
                        f"fields of its task: {', '.join(TASK_FIELDS)}); move it away to start the experiment over")
    return {task_key(r): r for r in entries}
