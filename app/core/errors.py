"""Domain errors of the core. The server maps them to HTTP in one place."""

from __future__ import annotations

from dataclasses import dataclass, field

# What a JSON file nested past what the parser recurses through (RecursionError) is told.
JSON_TOO_DEEP = "JSON nested too deeply to read (hundreds of levels of [ or {); write it flat"


class KnotsError(Exception):
    """Base class of every error the core raises on purpose."""


@dataclass
class Problem:
    """One thing wrong with an input, located as precisely as we can."""

    message: str
    file: str | None = None
    line: int | None = None
    field: str | None = None

    def __str__(self) -> str:
        where = self.file or ""
        if self.line is not None:
            where += f":{self.line}"
        if self.field:
            where += f" [{self.field}]" if where else f"[{self.field}]"
        return f"{where}: {self.message}" if where else self.message

    def as_dict(self) -> dict[str, object]:
        return {"file": self.file, "line": self.line, "field": self.field, "message": self.message}


class InputError(KnotsError):
    """Bad user input: carries one or more located problems."""

    def __init__(self, problems: Problem | str | list[Problem], **where: object) -> None:
        if isinstance(problems, str):
            problems = [Problem(problems, **where)]  # type: ignore[arg-type]
        elif isinstance(problems, Problem):
            problems = [problems]
        self.problems: list[Problem] = problems
        super().__init__("; ".join(str(p) for p in problems))


@dataclass
class ProblemList:
    """Collects problems so validation can report all of them at once."""

    problems: list[Problem] = field(default_factory=list)

    def add(
        self, message: str, *, file: str | None = None, line: int | None = None, field: str | None = None
    ) -> None:
        self.problems.append(Problem(message, file=file, line=line, field=field))

    def raise_if_any(self) -> None:
        if self.problems:
            raise InputError(list(self.problems))

    def __bool__(self) -> bool:
        return bool(self.problems)
