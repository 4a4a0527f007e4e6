;; Blocksworld with two hands: a small two-arm stacking domain for the generic operators'
;; and the stacks renderer's tests (the arms act at once where they do not interfere).
(define (domain two-hands)
  (:requirements :strips :typing :equality :negative-preconditions)
  (:types block hand)
  (:predicates (on ?x - block ?y - block) (ontable ?x - block) (clear ?x - block)
               (empty ?h - hand) (holding ?h - hand ?x - block))
  (:action pick-up
    :parameters (?h - hand ?x - block)
    :precondition (and (empty ?h) (clear ?x) (ontable ?x))
    :effect (and (not (ontable ?x)) (not (clear ?x)) (not (empty ?h)) (holding ?h ?x)))
  (:action put-down
    :parameters (?h - hand ?x - block)
    :precondition (holding ?h ?x)
    :effect (and (not (holding ?h ?x)) (clear ?x) (empty ?h) (ontable ?x)))
  (:action stack
    :parameters (?h - hand ?x - block ?y - block)
    :precondition (and (holding ?h ?x) (clear ?y) (not (= ?x ?y)))
    :effect (and (not (holding ?h ?x)) (not (clear ?y)) (clear ?x) (empty ?h) (on ?x ?y)))
  (:action unstack
    :parameters (?h - hand ?x - block ?y - block)
    :precondition (and (on ?x ?y) (clear ?x) (empty ?h) (not (= ?x ?y)))
    :effect (and (holding ?h ?x) (clear ?y) (not (clear ?x)) (not (empty ?h)) (not (on ?x ?y)))))
