;; The objects and the default start of the Blocksworld scenario: five blocks a..e, all on
;; the table, the hand empty. No goal: the tasks (tasks.json) are the goals.
(define (problem five-blocks)
  (:domain blocksworld)
  (:objects a b c d e - block)
  (:init (ontable a) (ontable b) (ontable c) (ontable d) (ontable e)
         (clear a) (clear b) (clear c) (clear d) (clear e)
         (handempty)))
