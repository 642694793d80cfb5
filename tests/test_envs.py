"""Environments: maps, code-game rules, curriculum optimal steps."""

import numpy as np
import pytest

from npbrs.envs import (
    CURRICULUM,
    HALLWAYS,
    StateSet,
    Task,
    curriculum_task,
    make_code_game_world,
    make_domain,
    make_four_rooms,
    make_grid_world,
    make_mdp,
)
from npbrs.errors import InputError
from npbrs.rl import optimal_steps

UP, RIGHT, DOWN, LEFT, ENTER, IN_A, IN_B, IN_C = range(8)


@pytest.fixture(scope="module")
def world():
    return make_code_game_world("ABC")


def step(domain, state_tuple, action):
    s = domain.encode(state_tuple)
    return domain.decode(domain.next_states[s, action, 0])


def test_four_rooms_has_104_cells_and_four_hallways():
    domain = make_four_rooms()
    assert domain.num_states == 104
    cells = {tuple(c) for c in domain.cells}
    assert set(HALLWAYS.values()) == {(3, 6), (6, 2), (7, 9), (10, 6)}
    for hallway in HALLWAYS.values():
        assert hallway in cells
        # a hallway joins exactly two free neighbours through a wall gap
        free_neighbours = sum(
            domain.is_free(hallway[0] + dr, hallway[1] + dc)
            for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))
        )
        assert free_neighbours == 2


def test_grid_world_is_open_11_by_11():
    domain = make_grid_world()
    assert domain.num_states == 121
    assert {tuple(c) for c in domain.cells} == {(r, c) for r in range(1, 12) for c in range(1, 12)}


def test_moves_and_walls():
    domain = make_four_rooms()
    assert step(domain, (11, 11), UP) == (10, 11)
    assert step(domain, (11, 11), DOWN) == (11, 11)  # border wall
    assert step(domain, (1, 5), RIGHT) == (1, 5)  # inner wall
    assert step(domain, (3, 5), RIGHT) == (3, 6)  # into the top hallway


def test_slip_probabilities_sum_to_one_and_keep_the_intended_move_likeliest():
    domain = make_four_rooms(slip=0.2)
    assert np.allclose(domain.next_probs.sum(-1), 1.0)
    s = domain.encode((5, 3))
    up = domain.next_probs[s, UP]
    assert up.max() == pytest.approx(0.85)


def test_code_game_world_has_880_states(world):
    assert world.num_states == 880
    assert world.num_actions == 8


def test_enter_at_unsolved_game(world):
    assert step(world, (1, 1, 0, 0, 0, 0, 0, 0, 0), ENTER) == (1, 1, 1, 0, 0, 0, 0, 0, 0)
    assert step(world, (1, 11, 0, 0, 0, 0, 1, 0, 1), ENTER) == (1, 11, 1, 0, 0, 0, 1, 0, 1)


def test_enter_elsewhere_and_at_a_solved_game_does_nothing(world):
    assert step(world, (5, 5, 0, 0, 0, 0, 0, 0, 0), ENTER) == (5, 5, 0, 0, 0, 0, 0, 0, 0)
    solved = (11, 1, 0, 0, 0, 0, 0, 0, 1)  # game 3 (bottom-left) is done
    assert step(world, solved, ENTER) == solved


def test_correct_input_sets_the_next_bit(world):
    state = (1, 1, 1, 0, 0, 0, 0, 0, 0)
    state = step(world, state, IN_A)
    assert state == (1, 1, 1, 1, 0, 0, 0, 0, 0)
    state = step(world, state, IN_B)
    assert state == (1, 1, 1, 1, 1, 0, 0, 0, 0)
    state = step(world, state, IN_C)
    assert state == (1, 1, 1, 1, 1, 1, 0, 0, 0)


def test_wrong_input_clears_all_bits(world):
    assert step(world, (1, 1, 1, 1, 1, 0, 0, 0, 0), IN_A) == (1, 1, 1, 0, 0, 0, 0, 0, 0)
    assert step(world, (1, 1, 1, 0, 0, 0, 0, 0, 0), IN_C) == (1, 1, 1, 0, 0, 0, 0, 0, 0)
    # past a full password any input is wrong
    assert step(world, (1, 1, 1, 1, 1, 1, 0, 0, 0), IN_A) == (1, 1, 1, 0, 0, 0, 0, 0, 0)


def test_moves_inside_a_game_do_nothing(world):
    state = (11, 1, 1, 1, 0, 0, 0, 0, 0)
    for move in (UP, RIGHT, DOWN, LEFT):
        assert step(world, state, move) == state


def test_exit_with_full_password_solves_the_game(world):
    assert step(world, (1, 11, 1, 1, 1, 1, 0, 0, 0), ENTER) == (1, 11, 0, 0, 0, 0, 0, 1, 0)


def test_exit_without_full_password_clears_and_leaves_game_unsolved(world):
    assert step(world, (1, 11, 1, 1, 1, 0, 0, 0, 0), ENTER) == (1, 11, 0, 0, 0, 0, 0, 0, 0)


def test_input_outside_a_game_does_nothing(world):
    for action in (IN_A, IN_B, IN_C):
        assert step(world, (1, 1, 0, 0, 0, 0, 0, 0, 0), action) == (1, 1, 0, 0, 0, 0, 0, 0, 0)
        assert step(world, (6, 8, 0, 0, 0, 0, 1, 0, 0), action) == (6, 8, 0, 0, 0, 0, 1, 0, 0)


def test_password_is_a_constructor_argument():
    bca = make_code_game_world("B-C-A")
    state = (1, 1, 1, 0, 0, 0, 0, 0, 0)
    assert step(bca, state, IN_A) == state  # 'A' is not the first character of BCA
    for action in (IN_B, IN_C, IN_A):
        state = step(bca, state, action)
    assert step(bca, state, ENTER) == (1, 1, 0, 0, 0, 0, 1, 0, 0)


@pytest.mark.parametrize("password", ["ABA", "ABCD", "AB", "XYZ"])
def test_invalid_passwords_are_rejected(password):
    with pytest.raises(InputError, match="permutation"):
        make_code_game_world(password)


DISSERTATION_OPTIMAL_STEPS = {1: 12, 2: 14, 3: 20, 4: 20, 5: 17, 6: 19, 7: 25, 8: 67}


@pytest.mark.parametrize("password", ["ABC", "CAB"])
def test_curriculum_optimal_steps(password):
    domain = make_code_game_world(password)
    found = {n: optimal_steps(make_mdp(domain, t)) for n, t in CURRICULUM.items()}
    assert found == DISSERTATION_OPTIMAL_STEPS


def test_task_binding_rewards_and_terminals(world):
    mdp = make_mdp(world, curriculum_task(1))
    goal = world.encode((11, 1, 0, 0, 0, 0, 0, 0, 0))
    before = world.encode((11, 2, 0, 0, 0, 0, 0, 0, 0))
    assert bool(mdp.terminal[goal])
    assert float(mdp.rewards[before, LEFT, 0]) == 1.0
    assert float(mdp.rewards[before, RIGHT, 0]) == -1.0
    assert float(np.asarray(mdp.start_probs).sum()) == pytest.approx(1.0)
    assert int((np.asarray(mdp.start_probs) > 0).sum()) == 8  # done bits are free


def test_unknown_task_and_bad_cells_are_rejected(world):
    with pytest.raises(InputError, match="unknown task"):
        curriculum_task(9)
    with pytest.raises(InputError, match="wall"):
        make_mdp(world, Task("bad", StateSet((0, 0)), StateSet("bottom-left")))
    with pytest.raises(InputError, match="wall"):
        make_mdp(make_four_rooms(), Task("bad", StateSet((1, 6)), StateSet((11, 11))))
    with pytest.raises(InputError, match="unknown position"):
        StateSet("middle").cell()
    with pytest.raises(InputError, match="unknown env"):
        make_domain("five-rooms")


def test_encode_decode_round_trip(world):
    for s in range(0, world.num_states, 37):
        assert world.encode(world.decode(s)) == s
    with pytest.raises(InputError):
        world.encode((0, 0, 0, 0, 0, 0, 0, 0, 0))
    with pytest.raises(InputError):
        world.decode(880)


def test_cell_and_flag_features_share_a_cell_across_flags(world):
    from npbrs.envs.features import cell_flag_features, reward_features

    features = cell_flag_features(world)
    num_cells = len(world.cells)
    assert features.shape == (world.num_states, num_cells + len(world.state_fields) - 2)
    assert np.all(features[:, :num_cells].sum(axis=1) == 1)  # exactly one cell each
    # Two states on one cell with other flags: the same cell column, different flags.
    table = np.asarray(world.state_table)
    same_cell = np.flatnonzero((table[:, :2] == table[0, :2]).all(axis=1))
    assert len(same_cell) > 1
    a, b = same_cell[0], same_cell[-1]
    np.testing.assert_array_equal(features[a, :num_cells], features[b, :num_cells])
    np.testing.assert_array_equal(features[b, num_cells:], (table[b, 2:] != 0))
    assert np.array_equal(reward_features(world, "states"), np.eye(world.num_states))
    with pytest.raises(InputError, match="unknown reward features 'pixels'; valid: states"):
        reward_features(world, "pixels")


def test_tile_features_group_the_cells_of_a_tile():
    from npbrs.envs.features import reward_features

    rooms = make_domain("four-rooms")
    for kind, size, num_tiles in (("tiles2", 2, 36), ("tiles3", 3, 16)):
        features = reward_features(rooms, kind)
        assert features.shape == (rooms.num_states, num_tiles)  # no flags in four-rooms
        assert np.all(features.sum(axis=1) == 1) and np.all(features.sum(axis=0) >= 1)
        tiles = np.asarray(rooms.state_table)[:, :2] // size
        same = (tiles[:, None] == tiles[None, :]).all(axis=-1)
        np.testing.assert_array_equal(features @ features.T, same)  # one column per tile
