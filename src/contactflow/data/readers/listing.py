"""What every reader whose episodes are a fixed, ordered list of ids shares: ``len``,
``episode_ids``, iteration, and resolving an index or an id (a ValidationError naming the
dataset for an unknown id)."""

from __future__ import annotations

from pathlib import Path

from contactflow.core.errors import ValidationError


class ListedEpisodes:
    """Mixin: the reader sets ``self._ids`` (its episode ids, in order) and defines ``load_episode``;
    ``episode_noun`` names the ids in errors ("TACO view ids")."""

    _ids: list[str]
    episode_noun = "episode ids"

    def __len__(self) -> int:
        return len(self._ids)

    @property
    def episode_ids(self) -> list[str]:
        return list(self._ids)

    def __iter__(self):
        for i in range(len(self)):
            yield self.load_episode(i)

    def _index(self, index_or_id: int | str, where: str | Path) -> int:
        """The position of an episode given by index or id (``where``: the dataset, for the error)."""
        if isinstance(index_or_id, str):
            if index_or_id not in self._ids:
                raise ValidationError("episode", f"one of {len(self._ids)} {self.episode_noun}", repr(index_or_id),
                                      where)
            return self._ids.index(index_or_id)
        return int(index_or_id)
