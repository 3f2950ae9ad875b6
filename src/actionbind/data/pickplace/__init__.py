"""Pick-and-place data: collection of training transitions and expert demos (:mod:`.collect`), the file
format (:mod:`.store`), model batches (:mod:`.datasets`) and the simulated negatives of the action ranking
(:mod:`.negatives`)."""
